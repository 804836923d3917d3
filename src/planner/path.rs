//! Visiting order and joint-space path checks.
//!
//! The arm moves between poses along straight lines in joint space (what a
//! controller's joint move does). A segment is checked at intermediate configurations
//! no more than `resolution` radians apart on any joint; joint limits need no check
//! inside a segment (the limit box is convex and both ends are inside it).
//!
//! Travel cost of a segment is its duration for a synchronised joint move at full
//! speed: `max_i |Δq_i| / v_max_i` (seconds, acceleration ignored). The order is
//! built by nearest neighbour from the start configuration, taking the nearest pose
//! whose segment is collision-free, then improved by 2-opt moves. A blocked segment
//! between two poses may be replaced by the detour through the start configuration
//! (the planner keeps only candidates with a clear segment from the start, so every
//! pair is connected that way); a pose that neither reaches is dropped (the caller
//! may replace it).

use crate::kinematics::JointLimit;
use std::collections::HashMap;

/// Duration of a synchronised joint move, seconds.
pub fn travel_time(limits: &[JointLimit], a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .zip(limits)
        .map(|((x, y), l)| (x - y).abs() / l.max_velocity)
        .fold(0.0, f64::max)
}

/// Whether the straight joint-space segment `a`-`b` is clear at the resolution
/// (radians), with `clear(q)` judging one configuration; the ends are not re-checked.
pub fn segment_clear(
    a: &[f64],
    b: &[f64],
    resolution: f64,
    clear: &dyn Fn(&[f64]) -> bool,
) -> bool {
    let span = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    let steps = (span / resolution.max(1e-6)).ceil() as usize;
    let mut q = a.to_vec();
    for s in 1..steps {
        let t = s as f64 / steps as f64;
        for (k, v) in q.iter_mut().enumerate() {
            *v = a[k] + t * (b[k] - a[k]);
        }
        if !clear(&q) {
            return false;
        }
    }
    true
}

/// An ordered tour.
#[derive(Debug, Clone, PartialEq)]
pub struct Tour {
    /// Indices into the poses in visiting order.
    pub order: Vec<usize>,
    /// Per visit: whether the move goes through the start configuration (the direct
    /// segment is blocked, both legs through the start are clear).
    pub via_start: Vec<bool>,
    /// Indices of poses that neither a direct segment nor the detour reaches.
    pub dropped: Vec<usize>,
    /// Total travel time from the start, seconds.
    pub travel_s: f64,
    /// Segments checked.
    pub segments_checked: usize,
}

/// Orders `poses` from `start` (see the module doc). `clear(q)` judges one
/// configuration. A blocked segment may be replaced by the detour through `start`.
pub fn order_poses(
    limits: &[JointLimit],
    start: &[f64],
    poses: &[Vec<f64>],
    resolution: f64,
    clear: &dyn Fn(&[f64]) -> bool,
) -> Tour {
    // Node 0 is the start, node i + 1 is pose i.
    let node = |i: usize| -> &[f64] { if i == 0 { start } else { &poses[i - 1] } };
    let cost = |i: usize, j: usize| travel_time(limits, node(i), node(j));
    let memo = std::cell::RefCell::new(HashMap::<(usize, usize), bool>::new());
    let free = |i: usize, j: usize| -> bool {
        let key = (i.min(j), i.max(j));
        if let Some(v) = memo.borrow().get(&key) {
            return *v;
        }
        let v = segment_clear(node(i), node(j), resolution, clear);
        memo.borrow_mut().insert(key, v);
        v
    };
    // Effective edge: (cost, via start), or None if blocked both ways.
    let edge = |i: usize, j: usize| -> Option<(f64, bool)> {
        if free(i, j) {
            Some((cost(i, j), false))
        } else if i != 0 && j != 0 && free(i, 0) && free(0, j) {
            Some((cost(i, 0) + cost(0, j), true))
        } else {
            None
        }
    };
    let mut path = vec![0usize];
    let mut left: Vec<usize> = (1..=poses.len()).collect();
    let mut dropped = Vec::new();
    while !left.is_empty() {
        let cur = path[path.len() - 1];
        let mut by_cost: Vec<usize> = left.clone();
        by_cost.sort_by(|a, b| cost(cur, *a).total_cmp(&cost(cur, *b)));
        let next = by_cost.iter().copied().find(|&n| free(cur, n)).or_else(|| {
            by_cost
                .iter()
                .filter_map(|&n| edge(cur, n).map(|(c, _)| (n, c)))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(n, _)| n)
        });
        match next {
            Some(n) => {
                path.push(n);
                left.retain(|&x| x != n);
            }
            None => {
                // Nothing is reachable from here: drop the nearest and go on.
                let n = by_cost[0];
                dropped.push(n - 1);
                left.retain(|&x| x != n);
            }
        }
    }
    // 2-opt on the open path with a fixed start: reverse path[i..=j].
    let eff = |i: usize, j: usize| edge(i, j).map_or(f64::INFINITY, |e| e.0);
    let mut improved = true;
    let mut rounds = 0;
    while improved && rounds < 20 {
        improved = false;
        rounds += 1;
        for i in 1..path.len() {
            for j in i + 1..path.len() {
                let (a, b, c) = (path[i - 1], path[i], path[j]);
                let next = path.get(j + 1).copied();
                let old = eff(a, b) + next.map_or(0.0, |d| eff(c, d));
                // Direct costs bound the new edges from below: check paths only then.
                let bound = cost(a, c) + next.map_or(0.0, |d| cost(b, d));
                if bound + 1e-9 >= old {
                    continue;
                }
                let new = eff(a, c) + next.map_or(0.0, |d| eff(b, d));
                if new + 1e-9 < old {
                    path[i..=j].reverse();
                    improved = true;
                }
            }
        }
    }
    let edges: Vec<(f64, bool)> = path
        .windows(2)
        .map(|w| edge(w[0], w[1]).unwrap_or((f64::INFINITY, false)))
        .collect();
    let segments_checked = memo.borrow().len();
    Tour {
        order: path[1..].iter().map(|n| n - 1).collect(),
        via_start: edges.iter().map(|e| e.1).collect(),
        dropped,
        travel_s: edges.iter().map(|e| e.0).sum(),
        segments_checked,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits(n: usize) -> Vec<JointLimit> {
        vec![
            JointLimit {
                lower: -3.0,
                upper: 3.0,
                max_velocity: 1.0,
                max_acceleration: 1.0,
            };
            n
        ]
    }

    #[test]
    fn orders_along_a_line_and_avoids_walls() {
        let l = limits(1);
        let poses: Vec<Vec<f64>> = [2.0, -1.0, 1.0, 0.5, -2.0]
            .iter()
            .map(|v| vec![*v])
            .collect();
        let tour = order_poses(&l, &[0.0], &poses, 0.01, &|_| true);
        assert!(tour.dropped.is_empty());
        // Best open tour from 0 goes one way then the other: 0.5, 1, 2, -1, -2 (6 s)
        // or -1, -2, 0.5, 1, 2 (7 s).
        assert!((tour.travel_s - 6.0).abs() < 1e-9, "{tour:?}");
        // A wall at 1.5 that nothing may cross: the pose beyond it is dropped.
        let wall = |q: &[f64]| !(q[0] > 1.45 && q[0] < 1.55);
        let tour = order_poses(&l, &[0.0], &poses, 0.01, &wall);
        assert_eq!(tour.dropped, vec![0]);
        assert_eq!(tour.order.len(), 4);
        // 2D: a post at (1, 0) between the two poses: the second move detours through
        // the start.
        let l2 = limits(2);
        let post = |q: &[f64]| (q[0] - 1.0).hypot(q[1]) > 0.2;
        let pts = vec![vec![1.0, 1.0], vec![1.0, -1.0]];
        let tour = order_poses(&l2, &[0.0, 0.0], &pts, 0.01, &post);
        assert!(tour.dropped.is_empty(), "{tour:?}");
        assert_eq!(tour.via_start, vec![false, true]);
        assert!((tour.travel_s - 3.0).abs() < 1e-9, "{tour:?}");
        assert!(segment_clear(&[0.0], &[1.0], 0.01, &wall));
        assert!(!segment_clear(&[0.0], &[2.0], 0.01, &wall));
        assert!(!segment_clear(&[0.0], &[2.0], 0.2, &|q: &[f64]| (q[0]
            - 1.5)
            .abs()
            > 0.25));
    }
}
