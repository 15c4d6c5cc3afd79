//! Where the time goes: the engine marks its phases (world build, settle,
//! knife stroke, physics step, split, render, shard encoding, hashing,
//! writing) with `tracing` spans of target [`TARGET`], and
//! [`PhaseProfile`], a `tracing-subscriber` layer, sums each phase's wall
//! and CPU time.
//!
//! Times are *exclusive*: a phase entered inside another (a physics step
//! inside a settle) is counted once, under its own name, and not again
//! under the outer one. CPU time is the calling thread's
//! (`CLOCK_THREAD_CPUTIME_ID`): work a library does on threads of its own
//! (lavapipe rasterises on its queue thread) shows as wall time only, and
//! as the difference between the process's CPU time and the phases' sum.
//!
//! Install it with [`PhaseProfile::filter`], so that it enables the phase
//! spans and nothing else; with no `PhaseProfile` installed the spans are
//! disabled at their call sites and cost a relaxed atomic load each.
//!
//! ```
//! use mandoline::core::profile::PhaseProfile;
//! use tracing_subscriber::{Layer, layer::SubscriberExt};
//! let profile = PhaseProfile::default();
//! let subscriber = tracing_subscriber::registry().with(profile.clone().with_filter(PhaseProfile::filter()));
//! tracing::subscriber::with_default(subscriber, || {
//!     let _phase = tracing::trace_span!(target: "mandoline::phase", "settle").entered();
//! });
//! assert_eq!(profile.totals()["settle"].calls, 1);
//! ```

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tracing::span;
use tracing_subscriber::Layer;
use tracing_subscriber::layer::Context;
use tracing_subscriber::registry::LookupSpan;

/// The `tracing` target of the engine's phase spans.
pub const TARGET: &str = "mandoline::phase";

/// Enters a phase span (target [`TARGET`]) until the guard drops.
#[macro_export]
#[doc(hidden)]
macro_rules! phase {
    ($name:literal) => {
        tracing::trace_span!(target: "mandoline::phase", $name).entered()
    };
}

/// What one phase cost, summed over every entry of its span.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PhaseTotals {
    /// Times the span was entered.
    pub calls: u64,
    /// Wall time inside it, not counting phases entered inside it.
    pub wall: Duration,
    /// The entering thread's CPU time inside it, likewise exclusive.
    pub cpu: Duration,
}

/// A `tracing-subscriber` layer that sums the time of the spans of target
/// [`TARGET`] by name. Clones share their totals: keep one, install the
/// other.
#[derive(Clone, Debug, Default)]
pub struct PhaseProfile {
    totals: Arc<Mutex<BTreeMap<&'static str, PhaseTotals>>>,
}

/// One open phase on this thread.
struct Open {
    id: span::Id,
    name: &'static str,
    wall: Instant,
    cpu: Duration,
    inner_wall: Duration,
    inner_cpu: Duration,
}

thread_local! {
    static OPEN: RefCell<Vec<Open>> = const { RefCell::new(Vec::new()) };
}

/// The calling thread's CPU time.
pub fn thread_cpu_time() -> Duration {
    clock(libc::CLOCK_THREAD_CPUTIME_ID)
}

/// The whole process's CPU time, every thread's, user and system.
pub fn process_cpu_time() -> Duration {
    clock(libc::CLOCK_PROCESS_CPUTIME_ID)
}

fn clock(which: libc::clockid_t) -> Duration {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec, and `which` a clock id
    // every Linux kernel since 2.6.12 knows; on failure it stays zero.
    let rc = unsafe { libc::clock_gettime(which, &mut ts) };
    if rc != 0 {
        return Duration::ZERO;
    }
    Duration::new(ts.tv_sec.max(0) as u64, ts.tv_nsec.clamp(0, 999_999_999) as u32)
}

impl PhaseProfile {
    /// The per-layer filter to install this layer with: the phase spans
    /// ([`TARGET`], any level) and nothing else.
    pub fn filter() -> tracing_subscriber::filter::Targets {
        tracing_subscriber::filter::Targets::new().with_target(TARGET, tracing::Level::TRACE)
    }

    /// The totals so far, by phase name.
    pub fn totals(&self) -> BTreeMap<&'static str, PhaseTotals> {
        self.totals.lock().map(|t| t.clone()).unwrap_or_else(|e| e.into_inner().clone())
    }

    /// Forgets every total.
    pub fn reset(&self) {
        match self.totals.lock() {
            Ok(mut t) => t.clear(),
            Err(e) => e.into_inner().clear(),
        }
    }

    fn add(&self, name: &'static str, wall: Duration, cpu: Duration) {
        let mut totals = match self.totals.lock() {
            Ok(t) => t,
            Err(e) => e.into_inner(),
        };
        let t = totals.entry(name).or_default();
        t.calls += 1;
        t.wall += wall;
        t.cpu += cpu;
    }
}

impl<S> Layer<S> for PhaseProfile
where
    S: tracing::Subscriber + for<'a> LookupSpan<'a>,
{
    fn on_enter(&self, id: &span::Id, ctx: Context<'_, S>) {
        let Some(span) = ctx.span(id) else { return };
        if span.metadata().target() != TARGET {
            return;
        }
        let open = Open {
            id: id.clone(),
            name: span.metadata().name(),
            wall: Instant::now(),
            cpu: thread_cpu_time(),
            inner_wall: Duration::ZERO,
            inner_cpu: Duration::ZERO,
        };
        OPEN.with(|o| o.borrow_mut().push(open));
    }

    fn on_exit(&self, id: &span::Id, _ctx: Context<'_, S>) {
        let closed = OPEN.with(|o| {
            let mut o = o.borrow_mut();
            // Spans exit in the order they were entered on a thread; one
            // that is not on top was entered before this layer saw it.
            if o.last().is_some_and(|top| &top.id == id) { o.pop() } else { None }
        });
        let Some(open) = closed else { return };
        let wall = open.wall.elapsed();
        let cpu = thread_cpu_time().saturating_sub(open.cpu);
        OPEN.with(|o| {
            if let Some(outer) = o.borrow_mut().last_mut() {
                outer.inner_wall += wall;
                outer.inner_cpu += cpu;
            }
        });
        self.add(open.name, wall.saturating_sub(open.inner_wall), cpu.saturating_sub(open.inner_cpu));
    }
}

/// A per-phase table: each phase's calls and its wall and CPU
/// milliseconds per `per` (a sample, say), largest CPU first, then the
/// process's CPU time that no phase on a calling thread accounts for.
pub fn table(totals: &BTreeMap<&'static str, PhaseTotals>, per: u64, process_cpu: Duration) -> String {
    let per = per.max(1) as f64;
    let ms = |d: Duration| d.as_secs_f64() * 1e3 / per;
    let mut rows: Vec<_> = totals.iter().collect();
    rows.sort_by(|a, b| b.1.cpu.cmp(&a.1.cpu).then(a.0.cmp(b.0)));
    let mut out = format!("{:<28} {:>10} {:>12} {:>12}\n", "phase", "calls", "wall ms", "cpu ms");
    let (mut wall, mut cpu) = (Duration::ZERO, Duration::ZERO);
    for (name, t) in rows {
        out += &format!("{name:<28} {:>10} {:>12.3} {:>12.3}\n", t.calls, ms(t.wall), ms(t.cpu));
        wall += t.wall;
        cpu += t.cpu;
    }
    out += &format!("{:<28} {:>10} {:>12.3} {:>12.3}\n", "sum of phases", "", ms(wall), ms(cpu));
    out += &format!(
        "{:<28} {:>10} {:>12} {:>12.3}\n",
        "other threads and unmarked",
        "",
        "",
        ms(process_cpu.saturating_sub(cpu))
    );
    out += &format!("{:<28} {:>10} {:>12} {:>12.3}\n", "process cpu", "", "", ms(process_cpu));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracing_subscriber::layer::SubscriberExt;

    fn spin(d: Duration) {
        let t = Instant::now();
        while t.elapsed() < d {
            std::hint::black_box(0u64);
        }
    }

    #[test]
    fn nested_phases_are_counted_once_each() {
        let profile = PhaseProfile::default();
        let subscriber =
            tracing_subscriber::registry().with(profile.clone().with_filter(PhaseProfile::filter()));
        tracing::subscriber::with_default(subscriber, || {
            for _ in 0..2 {
                let _outer = crate::phase!("outer");
                spin(Duration::from_millis(5));
                {
                    let _inner = crate::phase!("inner");
                    spin(Duration::from_millis(100));
                }
            }
            // Spans of other targets are not phases.
            let _other = tracing::info_span!("not a phase").entered();
            spin(Duration::from_millis(5));
        });
        let t = profile.totals();
        assert_eq!(t.keys().copied().collect::<Vec<_>>(), ["inner", "outer"]);
        assert_eq!((t["outer"].calls, t["inner"].calls), (2, 2));
        // Exclusive: outer holds its own 2 x 5 ms, not inner's 2 x 100 ms
        // as well (it would then hold at least 210 ms).
        let (outer, inner) = (t["outer"].wall, t["inner"].wall);
        assert!(outer >= Duration::from_millis(10) && inner >= Duration::from_millis(200), "{t:?}");
        assert!(outer < inner, "the inner phase's time is counted in the outer one: {t:?}");
        assert!(t["inner"].cpu > Duration::ZERO, "a busy loop is CPU time: {t:?}");
        assert!(t["inner"].cpu <= inner + Duration::from_millis(5), "{t:?}");
        let text = table(&t, 2, process_cpu_time());
        assert!(text.contains("inner") && text.contains("process cpu"), "{text}");
        profile.reset();
        assert!(profile.totals().is_empty());
    }
}
