//! When the tick splits its work over two threads, and how. Apart because
//! it is the controller's one use of threads, and the rule is the same for
//! every stage that splits: only work whose result does not depend on the
//! split (each item written by one thread, every sum in a fixed order), so
//! a tick gives the same bits on one core as on two.

use std::sync::OnceLock;

/// The smallest swarm whose tick splits over two threads (below it,
/// starting a thread costs more than it saves).
pub(super) const SPLIT_MIN: usize = 512;

/// Whether work over `n` UAVs splits: `n` at least `min` (or
/// [`SPLIT_MIN`]) and a second processor to run on.
pub(super) fn two_threads(n: usize, min: Option<usize>) -> bool {
    static PARALLEL: OnceLock<usize> = OnceLock::new();
    n >= min.unwrap_or(SPLIT_MIN)
        && *PARALLEL.get_or_init(|| std::thread::available_parallelism().map_or(1, |p| p.get())) >= 2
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
    std::thread::scope(|s| {
        s.spawn(|| f(0, first, s0));
        f(m, second, s1);
    });
}
