//! Exact Euclidean distance transform (Felzenszwalb and Huttenlocher,
//! "Distance Transforms of Sampled Functions", 2012): the squared distance
//! from every cell centre to the nearest feature cell, computed separably —
//! one exact 1D pass along rows (a two-sweep scan, since the input is
//! binary), then the 1D lower envelope of parabolas along columns. O(n) per
//! cell, no approximation.

/// Squared distance (in cells^2) from each cell to the nearest cell where
/// `feature` is true; `f64::INFINITY` everywhere when there is no feature.
/// `feature` is row-major with `cols` entries per row.
pub fn squared_edt(feature: &[bool], rows: usize, cols: usize) -> Vec<f64> {
    let mut out = vec![f64::INFINITY; rows * cols];
    if rows == 0 || cols == 0 {
        return out;
    }
    // Pass 1, along each row: distance to the nearest feature in that row.
    for r in 0..rows {
        let line = &feature[r * cols..(r + 1) * cols];
        let dst = &mut out[r * cols..(r + 1) * cols];
        let mut last: Option<usize> = None;
        for c in 0..cols {
            if line[c] {
                last = Some(c);
            }
            if let Some(l) = last {
                let d = (c - l) as f64;
                dst[c] = d * d;
            }
        }
        let mut next: Option<usize> = None;
        for c in (0..cols).rev() {
            if line[c] {
                next = Some(c);
            }
            if let Some(n) = next {
                let d = (n - c) as f64;
                dst[c] = dst[c].min(d * d);
            }
        }
    }
    // Pass 2, along each column: lower envelope of parabolas.
    let mut f = vec![0.0; rows];
    let mut d = vec![0.0; rows];
    let mut v = vec![0usize; rows];
    let mut z = vec![0.0; rows + 1];
    for c in 0..cols {
        for r in 0..rows {
            f[r] = out[r * cols + c];
        }
        lower_envelope(&f, &mut d, &mut v, &mut z);
        for r in 0..rows {
            out[r * cols + c] = d[r];
        }
    }
    out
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
        if !f[q].is_finite() {
            continue;
        }
        let qf = q as f64;
        loop {
            let p = v[k];
            let pf = p as f64;
            let s = ((f[q] + qf * qf) - (f[p] + pf * pf)) / (2.0 * (qf - pf));
            if s <= z[k] && k > 0 {
                k -= 1;
                continue;
            }
            if s <= z[k] {
                // k == 0 and the new parabola dominates from -inf.
                v[0] = q;
                z[0] = f64::NEG_INFINITY;
                z[1] = f64::INFINITY;
                break;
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
