//! Rectangular linear sum assignment (minimum cost), the shortest-augmenting-path
//! Jonker-Volgenant variant of Crouse (2016), written to behave like SciPy's
//! `scipy.optimize.linear_sum_assignment`.
//!
//! Why our own instead of a crate: SORT's reference breaks ties (and handles rectangular
//! matrices) the way SciPy does, and box-for-box parity needs the same choice when two
//! assignments cost the same. `pathfinding::kuhn_munkres` needs `Ord` weights (no `f64`)
//! and rows <= columns, and `lapjv` pads rectangular matrices, which picks differently on
//! ties. This follows SciPy's order of operations: tall matrices are transposed, rows are
//! augmented in order, the column search list is filled in reverse, and among equally
//! cheap columns a free one is preferred. The result is sorted by row.

/// Why an assignment could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AssignmentError {
    #[error("cost matrix has {len} entries, expected {rows}x{cols}")]
    Shape {
        rows: usize,
        cols: usize,
        len: usize,
    },
    #[error("cost matrix contains NaN or -inf")]
    InvalidEntry,
    #[error("cost matrix is infeasible (no complete assignment of finite cost)")]
    Infeasible,
}

/// Minimum-cost assignment of a row-major `rows x cols` matrix. Returns `(row, col)` pairs
/// sorted by row; `min(rows, cols)` pairs. `+inf` entries mean "not allowed".
pub fn linear_sum_assignment(
    cost: &[f64],
    rows: usize,
    cols: usize,
) -> Result<Vec<(usize, usize)>, AssignmentError> {
    if cost.len() != rows * cols {
        return Err(AssignmentError::Shape {
            rows,
            cols,
            len: cost.len(),
        });
    }
    if rows == 0 || cols == 0 {
        return Ok(Vec::new());
    }
    if cost.iter().any(|c| c.is_nan() || *c == f64::NEG_INFINITY) {
        return Err(AssignmentError::InvalidEntry);
    }
    let transpose = cols < rows;
    let (nr, nc, owned);
    let c: &[f64] = if transpose {
        let mut t = vec![0.0; rows * cols];
        for i in 0..rows {
            for j in 0..cols {
                t[j * rows + i] = cost[i * cols + j];
            }
        }
        owned = t;
        nr = cols;
        nc = rows;
        &owned
    } else {
        nr = rows;
        nc = cols;
        cost
    };

    let mut u = vec![0.0f64; nr];
    let mut v = vec![0.0f64; nc];
    let mut shortest = vec![f64::INFINITY; nc];
    let mut path = vec![usize::MAX; nc];
    let mut col4row = vec![usize::MAX; nr];
    let mut row4col = vec![usize::MAX; nc];
    let mut sr = vec![false; nr];
    let mut sc = vec![false; nc];
    let mut remaining = vec![0usize; nc];

    for cur_row in 0..nr {
        // Shortest augmenting path from cur_row.
        let mut min_val = 0.0f64;
        let mut num_remaining = nc;
        for (it, r) in remaining.iter_mut().enumerate() {
            *r = nc - it - 1;
        }
        sr.fill(false);
        sc.fill(false);
        shortest.fill(f64::INFINITY);
        let mut i = cur_row;
        let sink = loop {
            let mut index = usize::MAX;
            let mut lowest = f64::INFINITY;
            sr[i] = true;
            for (it, &j) in remaining[..num_remaining].iter().enumerate() {
                let r = min_val + c[i * nc + j] - u[i] - v[j];
                if r < shortest[j] {
                    path[j] = i;
                    shortest[j] = r;
                }
                if shortest[j] < lowest || (shortest[j] == lowest && row4col[j] == usize::MAX) {
                    lowest = shortest[j];
                    index = it;
                }
            }
            min_val = lowest;
            if min_val == f64::INFINITY || index == usize::MAX {
                return Err(AssignmentError::Infeasible);
            }
            let j = remaining[index];
            sc[j] = true;
            num_remaining -= 1;
            remaining[index] = remaining[num_remaining];
            if row4col[j] == usize::MAX {
                break j;
            }
            i = row4col[j];
        };

        // Update the dual variables.
        u[cur_row] += min_val;
        for i in 0..nr {
            if sr[i] && i != cur_row {
                u[i] += min_val - shortest[col4row[i]];
            }
        }
        for j in 0..nc {
            if sc[j] {
                v[j] -= min_val - shortest[j];
            }
        }

        // Augment the previous solution.
        let mut j = sink;
        loop {
            let i = path[j];
            row4col[j] = i;
            std::mem::swap(&mut col4row[i], &mut j);
            if i == cur_row {
                break;
            }
        }
    }

    let mut out: Vec<(usize, usize)> = if transpose {
        col4row.iter().enumerate().map(|(i, &j)| (j, i)).collect()
    } else {
        col4row.iter().enumerate().map(|(i, &j)| (i, j)).collect()
    };
    out.sort_unstable();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn total(cost: &[f64], cols: usize, a: &[(usize, usize)]) -> f64 {
        a.iter().map(|&(i, j)| cost[i * cols + j]).sum()
    }

    #[test]
    fn square_matrix_optimum() {
        // SciPy's doc example: optimum 5 with rows -> cols [1, 0, 2].
        let c = [4.0, 1.0, 3.0, 2.0, 0.0, 5.0, 3.0, 2.0, 2.0];
        let a = linear_sum_assignment(&c, 3, 3).unwrap();
        assert_eq!(a, vec![(0, 1), (1, 0), (2, 2)]);
        assert_eq!(total(&c, 3, &a), 5.0);
    }

    #[test]
    fn constant_matrix_gives_identity_like_scipy() {
        let c = [1.0; 9];
        assert_eq!(
            linear_sum_assignment(&c, 3, 3).unwrap(),
            vec![(0, 0), (1, 1), (2, 2)]
        );
    }

    #[test]
    fn rectangular_both_ways() {
        // 2x3: row 0 wants col 2, row 1 wants col 0.
        let c = [5.0, 9.0, 1.0, 2.0, 8.0, 7.0];
        assert_eq!(
            linear_sum_assignment(&c, 2, 3).unwrap(),
            vec![(0, 2), (1, 0)]
        );
        // its transpose, 3x2
        let t = [5.0, 2.0, 9.0, 8.0, 1.0, 7.0];
        assert_eq!(
            linear_sum_assignment(&t, 3, 2).unwrap(),
            vec![(0, 1), (2, 0)]
        );
    }

    #[test]
    fn brute_force_agreement_on_small_matrices() {
        // Deterministic pseudo-random 4x4 matrices with small integer costs (many ties).
        let mut seed = 12345u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 33) % 5) as f64
        };
        for _ in 0..200 {
            let c: Vec<f64> = (0..16).map(|_| next()).collect();
            let a = linear_sum_assignment(&c, 4, 4).unwrap();
            let mut best = f64::INFINITY;
            let perms = permutations(4);
            for p in &perms {
                best = best.min((0..4).map(|i| c[i * 4 + p[i]]).sum());
            }
            assert_eq!(total(&c, 4, &a), best);
        }
    }

    fn permutations(n: usize) -> Vec<Vec<usize>> {
        if n == 1 {
            return vec![vec![0]];
        }
        let mut out = Vec::new();
        for p in permutations(n - 1) {
            for k in 0..n {
                let mut q = p.clone();
                q.insert(k, n - 1);
                out.push(q);
            }
        }
        out
    }

    #[test]
    fn infeasible_and_invalid() {
        let inf = f64::INFINITY;
        assert_eq!(
            linear_sum_assignment(&[inf, inf, 1.0, 2.0], 2, 2),
            Err(AssignmentError::Infeasible)
        );
        assert_eq!(
            linear_sum_assignment(&[f64::NAN], 1, 1),
            Err(AssignmentError::InvalidEntry)
        );
        assert!(linear_sum_assignment(&[], 0, 3).unwrap().is_empty());
    }
}
