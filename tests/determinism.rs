//! The same scene twice gives bit-identical results.

mod common;

use mandoline::engine::run::RunReport;

fn bits(r: &RunReport) -> Vec<(u32, [u32; 7], u64)> {
    r.fragments
        .iter()
        .map(|f| {
            let t = f.pose.translation.to_array();
            let q = f.pose.rotation.to_array();
            (f.id.0, [t[0], t[1], t[2], q[0], q[1], q[2], q[3]].map(f32::to_bits), f.volume.to_bits())
        })
        .collect()
}

#[test]
fn same_scene_twice_gives_bit_identical_final_poses() {
    for name in ["cucumber", "carrot_and_potato"] {
        let (a, dir_a) = common::run(common::scene(name));
        let (b, dir_b) = common::run(common::scene(name));
        assert_eq!(bits(&a), bits(&b), "{name}: final poses differ between two runs");
        assert_eq!(a.clock, b.clock);
        // The exported files are byte-identical too.
        for (pa, pb) in a.exports.iter().zip(&b.exports) {
            assert_eq!(pa.file_name(), pb.file_name());
            let (x, y) = (std::fs::read(pa).expect("read"), std::fs::read(pb).expect("read"));
            assert!(x == y, "{name}: {} differs", pa.display());
        }
        drop((dir_a, dir_b));
    }
}
