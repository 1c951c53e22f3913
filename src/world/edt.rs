//! Exact Euclidean distance transform (Felzenszwalb and Huttenlocher,
//! "Distance Transforms of Sampled Functions", 2012): the squared distance
//! from every cell centre to the nearest feature cell, computed separably —
//! one exact 1D pass along columns (a two-sweep scan, since the input is
//! binary), then the 1D lower envelope of parabolas along rows. O(n) per
//! cell, no approximation.

/// Squared distance (in cells^2) from each cell to the nearest cell where
/// `feature` is true; `f64::INFINITY` everywhere when there is no feature.
/// `feature` is row-major with `cols` entries per row.
pub fn squared_edt(feature: &[bool], rows: usize, cols: usize) -> Vec<f64> {
    let mut out = Vec::new();
    squared_edt_into(feature, true, rows, cols, &mut Vec::new(), &mut out);
    out
}

/// As [`squared_edt`], with the features being the cells equal to `want`,
/// into `out`, using `lin` as scratch (both resized): lets a caller run the
/// outside and inside transforms without fresh allocations.
pub fn squared_edt_into(
    feature: &[bool],
    want: bool,
    rows: usize,
    cols: usize,
    lin: &mut Vec<u32>,
    out: &mut Vec<f64>,
) {
    out.clear();
    out.resize(rows * cols, f64::INFINITY);
    if rows == 0 || cols == 0 {
        return;
    }
    // Pass 1, along each column: distance (in cells) to the nearest feature
    // in that column, as two sweeps over whole rows (contiguous, so the
    // compiler vectorises them).
    const NONE: u32 = u32::MAX;
    lin.clear();
    lin.resize(rows * cols, NONE);
    for r in 0..rows {
        let (done, rest) = lin.split_at_mut(r * cols);
        let cur = &mut rest[..cols];
        let feat = &feature[r * cols..(r + 1) * cols];
        if r == 0 {
            for (d, &f) in cur.iter_mut().zip(feat) {
                *d = if f == want { 0 } else { NONE };
            }
        } else {
            let prev = &done[(r - 1) * cols..r * cols];
            for ((d, &f), &p) in cur.iter_mut().zip(feat).zip(prev) {
                *d = if f == want { 0 } else { p.saturating_add(1) };
            }
        }
    }
    for r in (0..rows.saturating_sub(1)).rev() {
        let (head, tail) = lin.split_at_mut((r + 1) * cols);
        let cur = &mut head[r * cols..];
        let next = &tail[..cols];
        for (d, &n) in cur.iter_mut().zip(next) {
            *d = (*d).min(n.saturating_add(1));
        }
    }
    // Pass 2, along each row (contiguous): lower envelope of parabolas.
    let mut f = vec![0.0; cols];
    let mut v = vec![0usize; cols];
    let mut z = vec![0.0; cols + 1];
    for r in 0..rows {
        for (fc, &l) in f.iter_mut().zip(&lin[r * cols..(r + 1) * cols]) {
            *fc = if l == NONE {
                f64::INFINITY
            } else {
                let x = f64::from(l);
                x * x
            };
        }
        lower_envelope(&f, &mut out[r * cols..(r + 1) * cols], &mut v, &mut z);
    }
}

/// The 1D squared distance transform of a sampled function `f` (entries
/// may be infinite) into `d`: d[q] = min_p (q - p)^2 + f[p]. `v` and `z` are
/// scratch of length n and n + 1.
pub fn lower_envelope(f: &[f64], d: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    // Skip leading infinite samples: they never lie on the envelope.
    let Some(first) = f.iter().position(|x| x.is_finite()) else {
        d.iter_mut().for_each(|x| *x = f64::INFINITY);
        return;
    };
    let mut k = 0usize;
    v[0] = first;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in (first + 1)..n {
        let fq = f[q];
        if !fq.is_finite() {
            continue;
        }
        // Inside a run of zeros (feature cells) only the run's two ends can
        // be nearest to a cell outside it; the run itself is 0 (set below).
        // Skipping the interior keeps the result exact and makes the
        // common case (long runs of features) cheap.
        if fq == 0.0 && f[q - 1] == 0.0 && q + 1 < n && f[q + 1] == 0.0 {
            continue;
        }
        let qf = q as f64;
        let gq = fq + qf * qf;
        loop {
            let p = v[k];
            let pf = p as f64;
            let s = (gq - (f[p] + pf * pf)) / (2.0 * (qf - pf));
            // z[0] is -inf, so this never pops below the first parabola.
            if s <= z[k] {
                k -= 1;
                continue;
            }
            k += 1;
            v[k] = q;
            z[k] = s;
            z[k + 1] = f64::INFINITY;
            break;
        }
    }
    let mut k = 0usize;
    for (q, dq) in d.iter_mut().enumerate() {
        if f[q] == 0.0 {
            *dq = 0.0;
            continue;
        }
        let qf = q as f64;
        while z[k + 1] < qf {
            k += 1;
        }
        let p = v[k] as f64;
        *dq = (qf - p) * (qf - p) + f[v[k]];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn single_feature_is_exact() {
        let mut f = vec![false; 5 * 7];
        f[2 * 7 + 3] = true;
        let d = squared_edt(&f, 5, 7);
        for r in 0..5 {
            for c in 0..7 {
                let e = ((r as f64 - 2.0).powi(2)) + (c as f64 - 3.0).powi(2);
                assert_eq!(d[r * 7 + c], e);
            }
        }
    }

    #[test]
    fn no_feature_is_infinite() {
        let d = squared_edt(&[false; 6], 2, 3);
        assert!(d.iter().all(|x| x.is_infinite()));
    }
}
