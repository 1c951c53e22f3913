//! When the tick splits its work over two threads, and how. Apart because
//! it is the controller's one use of threads, and the rule is the same for
//! every stage that splits: only work whose result does not depend on the
//! split (each item written by one thread, every sum in a fixed order), so
//! a tick gives the same bits on one core as on two.
//!
//! The second thread is one worker kept for the life of the process (a
//! rayon pool of one), not a thread started per split: on the 2-core
//! virtual machine we measure on, starting and joining a scoped thread cost
//! about 85 us, and a new thread ran its first milliseconds on the caller's
//! core, so two 8 ms halves took 11.8 ms where the kept worker took 9.0.

use std::sync::OnceLock;

/// The smallest swarm whose tick splits over two threads (below it,
/// handing work to the other thread costs more than it saves).
pub(super) const SPLIT_MIN: usize = 512;

/// The worker that takes the first half of every split, when there is a
/// second processor for it and it could be started.
fn helper() -> Option<&'static rayon::ThreadPool> {
    static HELPER: OnceLock<Option<rayon::ThreadPool>> = OnceLock::new();
    HELPER
        .get_or_init(|| {
            if std::thread::available_parallelism().map_or(1, |p| p.get()) < 2 {
                return None;
            }
            let pool =
                rayon::ThreadPoolBuilder::new().num_threads(1).thread_name(|_| "swarm-tick".into()).build();
            pool.map_err(|e| {
                // The tick is the same on one thread, only slower.
                tracing::warn!("the tick's second thread could not start ({e}): the tick runs on one");
            })
            .ok()
        })
        .as_ref()
}

/// Whether work over `n` UAVs splits: `n` at least `min` (or
/// [`SPLIT_MIN`]) and a second thread to run on.
pub(super) fn two_threads(n: usize, min: Option<usize>) -> bool {
    n >= min.unwrap_or(SPLIT_MIN) && helper().is_some()
}

/// Runs `first` on the second thread and `then` on this one, and returns
/// when both are done; both here, in turn, when there is no second thread.
pub(super) fn join(first: impl FnOnce() + Send, then: impl FnOnce()) {
    match helper() {
        Some(pool) => pool.in_place_scope(|s| {
            s.spawn(|_| first());
            then();
        }),
        None => {
            first();
            then();
        }
    }
}

/// `f(start, chunk, scratch)` over `items`: in two halves on two threads
/// (one `scratch` each) when [`two_threads`] says so, else in one call.
pub(super) fn halves<T: Send, S: Send>(
    items: &mut [T],
    scratch: &mut [S; 2],
    f: impl Fn(usize, &mut [T], &mut S) + Sync,
) {
    let [s0, s1] = scratch;
    if !two_threads(items.len(), None) {
        f(0, items, s0);
        return;
    }
    let m = items.len() / 2;
    let (first, second) = items.split_at_mut(m);
    join(|| f(0, first, s0), || f(m, second, s1));
}
