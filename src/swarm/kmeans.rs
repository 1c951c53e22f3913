//! k-means over UAV positions (Section III-A, eq. 14-16): deterministic
//! (seeded k-means++ start), warm-startable from the previous centres, and
//! with a label matcher so cluster numbers stay stable from tick to tick.

use crate::frame::Vec2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Result of one k-means run.
#[derive(Debug, Clone, PartialEq)]
pub struct Clustering {
    /// Cluster centres (eq. 16), one per cluster.
    pub centroids: Vec<Vec2>,
    /// Cluster of each input point.
    pub labels: Vec<usize>,
    /// Square-error criterion E of eq. 15.
    pub sse: f64,
}

/// Lloyd's k-means of `points` into `k` clusters (`k` clamped to the number
/// of points). Starts from `init` when given (warm start: the previous
/// tick's cores, same length as `k`), else from a k-means++ draw with
/// `seed`. Stops when no label changes, or after `max_iter` rounds. A
/// cluster that empties keeps its previous centre. Deterministic.
pub fn kmeans(points: &[Vec2], k: usize, seed: u64, init: Option<&[Vec2]>, max_iter: usize) -> Clustering {
    let k = k.min(points.len());
    if k == 0 {
        return Clustering { centroids: Vec::new(), labels: vec![0; points.len()], sse: 0.0 };
    }
    let mut c: Vec<Vec2> = match init {
        Some(i) if i.len() == k && i.iter().all(|p| p.x.is_finite() && p.y.is_finite()) => i.to_vec(),
        _ => kmeans_pp(points, k, seed),
    };
    let mut labels = vec![usize::MAX; points.len()];
    for _ in 0..max_iter.max(1) {
        let mut changed = false;
        for (p, l) in points.iter().zip(labels.iter_mut()) {
            let best = nearest(&c, *p);
            if best != *l {
                *l = best;
                changed = true;
            }
        }
        let mut sum = vec![Vec2::zeros(); k];
        let mut cnt = vec![0usize; k];
        for (p, &l) in points.iter().zip(&labels) {
            sum[l] += p;
            cnt[l] += 1;
        }
        for j in 0..k {
            if cnt[j] > 0 {
                c[j] = sum[j] / cnt[j] as f64;
            }
        }
        if !changed {
            break;
        }
    }
    let sse = points.iter().zip(&labels).map(|(p, &l)| (p - c[l]).norm_squared()).sum();
    Clustering { centroids: c, labels, sse }
}

fn nearest(c: &[Vec2], p: Vec2) -> usize {
    let mut best = 0;
    let mut bd = f64::INFINITY;
    for (j, q) in c.iter().enumerate() {
        let d = (p - q).norm_squared();
        if d < bd {
            bd = d;
            best = j;
        }
    }
    best
}

fn kmeans_pp(points: &[Vec2], k: usize, seed: u64) -> Vec<Vec2> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut c = vec![points[rng.random_range(0..points.len())]];
    let mut d2: Vec<f64> = points.iter().map(|p| (p - c[0]).norm_squared()).collect();
    while c.len() < k {
        let total: f64 = d2.iter().sum();
        let next = if total > 0.0 && total.is_finite() {
            let mut x = rng.random::<f64>() * total;
            let mut pick = points.len() - 1;
            for (i, d) in d2.iter().enumerate() {
                if x < *d {
                    pick = i;
                    break;
                }
                x -= d;
            }
            pick
        } else {
            // Every point coincides with a centre: take the next in order.
            c.len() % points.len()
        };
        let p = points[next];
        c.push(p);
        for (q, d) in points.iter().zip(d2.iter_mut()) {
            *d = d.min((q - p).norm_squared());
        }
    }
    c
}

/// Matches `new` clusters to `old` labels by centre proximity: returns, for
/// each new cluster, the old label it takes (a permutation when the lengths
/// agree). Exhaustive for up to 7 clusters (minimum total distance),
/// greedy closest-pair-first beyond. New clusters with no old label left get
/// fresh labels `old.len()..`.
pub fn match_labels(old: &[Vec2], new: &[Vec2]) -> Vec<usize> {
    let (n, m) = (new.len(), old.len());
    if n <= 7 && m <= 7 && n == m {
        let mut perm: Vec<usize> = (0..n).collect();
        let mut best = perm.clone();
        let mut best_cost = f64::INFINITY;
        permute(&mut perm, 0, &mut |p| {
            let cost: f64 = p.iter().enumerate().map(|(i, &j)| (new[i] - old[j]).norm()).sum();
            if cost < best_cost - 1e-12 {
                best_cost = cost;
                best = p.to_vec();
            }
        });
        return best;
    }
    let mut pairs: Vec<(f64, usize, usize)> = Vec::with_capacity(n * m);
    for (i, a) in new.iter().enumerate() {
        for (j, b) in old.iter().enumerate() {
            pairs.push(((a - b).norm(), i, j));
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let mut out = vec![usize::MAX; n];
    let mut used = vec![false; m];
    for (_, i, j) in pairs {
        if out[i] == usize::MAX && !used[j] {
            out[i] = j;
            used[j] = true;
        }
    }
    let mut fresh = m;
    for o in out.iter_mut() {
        if *o == usize::MAX {
            *o = fresh;
            fresh += 1;
        }
    }
    out
}

fn permute(p: &mut Vec<usize>, i: usize, f: &mut impl FnMut(&[usize])) {
    if i == p.len() {
        f(p);
        return;
    }
    for j in i..p.len() {
        p.swap(i, j);
        permute(p, i + 1, f);
        p.swap(i, j);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blobs() -> Vec<Vec2> {
        let mut v = Vec::new();
        for (cx, cy) in [(0.0, 0.0), (100.0, 0.0), (0.0, 100.0)] {
            for i in 0..5 {
                v.push(Vec2::new(cx + i as f64, cy - i as f64 * 0.5));
            }
        }
        v
    }

    #[test]
    fn same_seed_same_clusters_and_blobs_found() {
        let p = blobs();
        let a = kmeans(&p, 3, 7, None, 50);
        let b = kmeans(&p, 3, 7, None, 50);
        assert_eq!(a, b);
        for blob in 0..3 {
            let l = a.labels[blob * 5];
            assert!(a.labels[blob * 5..blob * 5 + 5].iter().all(|&x| x == l));
        }
    }

    #[test]
    fn warm_start_and_matching_keep_labels() {
        let p = blobs();
        let a = kmeans(&p, 3, 7, None, 50);
        let moved: Vec<Vec2> = p.iter().map(|q| q + Vec2::new(2.0, 1.0)).collect();
        let b = kmeans(&moved, 3, 99, None, 50);
        let m = match_labels(&a.centroids, &b.centroids);
        for (la, lb) in a.labels.iter().zip(&b.labels) {
            assert_eq!(*la, m[*lb]);
        }
        let warm = kmeans(&moved, 3, 0, Some(&a.centroids), 50);
        assert_eq!(warm.labels, a.labels);
    }
}
