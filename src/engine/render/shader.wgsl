// Flat Lambert + ambient shading and metric z-depth (bit-cast into an R32Uint
// target, which both the Vulkan and GL backends can render to).

struct Uniforms {
    view_proj: mat4x4<f32>,
    eye: vec4<f32>,
    forward: vec4<f32>,
    towards_light: vec4<f32>,
    // x: ambient, y: diffuse
    weights: vec4<f32>,
};

@group(0) @binding(0) var<uniform> u: Uniforms;

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) albedo: vec3<f32>,
};

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) @interpolate(flat) normal: vec3<f32>,
    @location(2) @interpolate(flat) albedo: vec3<f32>,
};

@vertex
fn vs_main(v: VertexIn) -> VertexOut {
    var out: VertexOut;
    out.clip = u.view_proj * vec4<f32>(v.position, 1.0);
    out.world = v.position;
    out.normal = v.normal;
    out.albedo = v.albedo;
    return out;
}

struct FragmentOut {
    @location(0) colour: vec4<f32>,
    @location(1) depth: u32,
};

@fragment
fn fs_main(v: VertexOut) -> FragmentOut {
    var out: FragmentOut;
    let k = u.weights.x + u.weights.y * max(dot(v.normal, u.towards_light.xyz), 0.0);
    out.colour = vec4<f32>(min(v.albedo * k, vec3<f32>(1.0)), 1.0);
    out.depth = bitcast<u32>(dot(v.world - u.eye.xyz, u.forward.xyz));
    return out;
}
