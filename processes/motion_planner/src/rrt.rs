//! RRT-Connect (Kuffner & LaValle 2000) and shortcut smoothing, generic over a
//! [`Space`] so that they are tested on plain 2-D problems.
//!
//! RRT-Connect grows one tree from the start and one from the goal. Each iteration draws a
//! uniform sample, extends one tree one step (at most `max_step`, Euclidean) towards it, and
//! then greedily extends the other tree towards the new node until it reaches it (a path) or
//! is trapped; the trees swap roles every iteration. Nearest neighbours are a linear scan
//! (trees stay small on this problem).
//!
//! Smoothing ([`shortcut`]): a greedy pass connects each vertex to the farthest later vertex
//! it sees directly, then random partial shortcuts (two random points along the path,
//! joined when the straight edge between them is valid) shorten it further within a budget.

use std::time::{Duration, Instant};

use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// The configuration space a planner searches.
pub trait Space {
    /// Dimension.
    fn dim(&self) -> usize;
    /// A uniform random configuration.
    fn sample(&mut self, rng: &mut ChaCha8Rng, out: &mut [f64]);
    /// Whether a configuration is valid.
    fn valid(&mut self, q: &[f64]) -> bool;
    /// Whether the straight edge `from -> to` is valid (`from` is known to be valid; `to`
    /// must be checked).
    fn motion_valid(&mut self, from: &[f64], to: &[f64]) -> bool;
}

/// RRT-Connect settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RrtOptions {
    /// Longest tree edge.
    pub max_step: f64,
    /// Samples at most.
    pub max_samples: usize,
    /// Time at most.
    pub timeout: Duration,
    /// Try the direct edge first.
    pub try_direct: bool,
}

/// What a search did.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct RrtStats {
    /// Samples drawn.
    pub samples: usize,
    /// Nodes of both trees.
    pub nodes: usize,
    /// Whether the direct edge was valid.
    pub direct: bool,
    /// Time spent, ms.
    pub elapsed_ms: f64,
}

struct Tree {
    dim: usize,
    nodes: Vec<f64>,
    parent: Vec<usize>,
}

impl Tree {
    fn new(root: &[f64]) -> Self {
        Tree {
            dim: root.len(),
            nodes: root.to_vec(),
            parent: vec![usize::MAX],
        }
    }

    fn len(&self) -> usize {
        self.parent.len()
    }

    fn node(&self, i: usize) -> &[f64] {
        &self.nodes[i * self.dim..(i + 1) * self.dim]
    }

    fn push(&mut self, q: &[f64], parent: usize) -> usize {
        self.nodes.extend_from_slice(q);
        self.parent.push(parent);
        self.len() - 1
    }

    fn nearest(&self, q: &[f64]) -> usize {
        let mut best = (f64::INFINITY, 0);
        for (i, n) in self.nodes.chunks_exact(self.dim).enumerate() {
            let d: f64 = n.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum();
            if d < best.0 {
                best = (d, i);
            }
        }
        best.1
    }

    /// Root-to-`i` configurations.
    fn path_to(&self, mut i: usize) -> Vec<Vec<f64>> {
        let mut out = Vec::new();
        while i != usize::MAX {
            out.push(self.node(i).to_vec());
            i = self.parent[i];
        }
        out.reverse();
        out
    }
}

enum Extend {
    Trapped,
    Advanced(usize),
    Reached(usize),
}

fn extend<S: Space>(
    space: &mut S,
    tree: &mut Tree,
    target: &[f64],
    step: f64,
    buf: &mut Vec<f64>,
) -> Extend {
    let near = tree.nearest(target);
    let from = tree.node(near).to_vec();
    let d = distance(&from, target);
    buf.clear();
    let reached = d <= step;
    if reached {
        buf.extend_from_slice(target);
    } else {
        let s = step / d;
        buf.extend(from.iter().zip(target).map(|(a, b)| a + (b - a) * s));
    }
    if !space.motion_valid(&from, buf) {
        return Extend::Trapped;
    }
    let i = tree.push(buf, near);
    if reached {
        Extend::Reached(i)
    } else {
        Extend::Advanced(i)
    }
}

/// Euclidean distance.
pub fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// Finds a path `start -> goal` (both assumed valid); `None` when the budget runs out.
pub fn rrt_connect<S: Space>(
    space: &mut S,
    start: &[f64],
    goal: &[f64],
    options: &RrtOptions,
    rng: &mut ChaCha8Rng,
) -> (Option<Vec<Vec<f64>>>, RrtStats) {
    let t0 = Instant::now();
    let mut stats = RrtStats::default();
    let finish = |mut stats: RrtStats, path| {
        stats.elapsed_ms = t0.elapsed().as_secs_f64() * 1e3;
        (path, stats)
    };
    if options.try_direct && space.motion_valid(start, goal) {
        stats.direct = true;
        stats.nodes = 2;
        return finish(stats, Some(vec![start.to_vec(), goal.to_vec()]));
    }
    let mut trees = [Tree::new(start), Tree::new(goal)];
    let mut sample = vec![0.0; space.dim()];
    let mut buf = Vec::with_capacity(space.dim());
    let mut buf2 = Vec::with_capacity(space.dim());
    for i in 0..options.max_samples {
        if i % 16 == 0 && t0.elapsed() > options.timeout {
            break;
        }
        stats.samples += 1;
        space.sample(rng, &mut sample);
        let (a, b) = if i % 2 == 0 { (0, 1) } else { (1, 0) };
        let new = match extend(space, &mut trees[a], &sample, options.max_step, &mut buf) {
            Extend::Trapped => continue,
            Extend::Advanced(n) | Extend::Reached(n) => n,
        };
        let target = trees[a].node(new).to_vec();
        loop {
            match extend(space, &mut trees[b], &target, options.max_step, &mut buf2) {
                Extend::Trapped => break,
                Extend::Advanced(_) => continue,
                Extend::Reached(m) => {
                    let (from_start, from_goal) = if a == 0 { (new, m) } else { (m, new) };
                    let mut path = trees[0].path_to(from_start);
                    let mut back = trees[1].path_to(from_goal);
                    back.reverse();
                    // The connection node appears in both halves.
                    path.extend(back.into_iter().skip(1));
                    stats.nodes = trees[0].len() + trees[1].len();
                    return finish(stats, Some(path));
                }
            }
        }
    }
    stats.nodes = trees[0].len() + trees[1].len();
    finish(stats, None)
}

/// Length of a path (sum of Euclidean edge lengths).
pub fn path_length(path: &[Vec<f64>]) -> f64 {
    path.windows(2).map(|w| distance(&w[0], &w[1])).sum()
}

/// Shortcut smoothing (module docs): a greedy pass, then up to `attempts` random partial
/// shortcuts within `budget`. Every edge of the result was checked with
/// [`Space::motion_valid`].
pub fn shortcut<S: Space>(
    space: &mut S,
    path: Vec<Vec<f64>>,
    attempts: usize,
    budget: Duration,
    rng: &mut ChaCha8Rng,
) -> Vec<Vec<f64>> {
    let t0 = Instant::now();
    if path.len() <= 2 {
        return path;
    }
    // Greedy: from each kept vertex, the farthest vertex with a direct valid edge.
    let mut out = vec![path[0].clone()];
    let mut i = 0;
    while i < path.len() - 1 {
        let mut next = i + 1;
        for j in (i + 2..path.len()).rev() {
            if t0.elapsed() > budget {
                break;
            }
            if space.motion_valid(&path[i], &path[j]) {
                next = j;
                break;
            }
        }
        out.push(path[next].clone());
        i = next;
    }
    let mut path = out;
    for _ in 0..attempts {
        if path.len() <= 2 || t0.elapsed() > budget {
            break;
        }
        let cum: Vec<f64> = std::iter::once(0.0)
            .chain(path.windows(2).scan(0.0, |acc, w| {
                *acc += distance(&w[0], &w[1]);
                Some(*acc)
            }))
            .collect();
        let total = *cum.last().expect("non-empty");
        let mut t1 = rng.random_range(0.0..total);
        let mut t2 = rng.random_range(0.0..total);
        if t1 > t2 {
            std::mem::swap(&mut t1, &mut t2);
        }
        let seg = |t: f64| {
            cum.partition_point(|&c| c <= t)
                .saturating_sub(1)
                .min(path.len() - 2)
        };
        let (s1, s2) = (seg(t1), seg(t2));
        if s1 == s2 {
            continue;
        }
        let at = |s: usize, t: f64| -> Vec<f64> {
            let len = cum[s + 1] - cum[s];
            let f = if len > 0.0 { (t - cum[s]) / len } else { 0.0 };
            path[s]
                .iter()
                .zip(&path[s + 1])
                .map(|(a, b)| a + (b - a) * f)
                .collect()
        };
        let (a, b) = (at(s1, t1), at(s2, t2));
        if !space.motion_valid(&a, &b) {
            continue;
        }
        let mut next: Vec<Vec<f64>> = path[..=s1].to_vec();
        next.push(a);
        next.push(b);
        next.extend_from_slice(&path[s2 + 1..]);
        // Drop points that coincide with their predecessor.
        next.dedup_by(|x, y| distance(x, y) < 1e-9);
        path = next;
    }
    path
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// The unit square with a wall at x in [0.45, 0.55] from y = 0 to y = 0.8: paths from
    /// the left to the right must pass above it.
    struct Wall {
        checks: usize,
    }

    impl Wall {
        fn free(q: &[f64]) -> bool {
            let inside = q.iter().all(|v| (0.0..=1.0).contains(v));
            inside && !((0.45..=0.55).contains(&q[0]) && q[1] <= 0.8)
        }
    }

    impl Space for Wall {
        fn dim(&self) -> usize {
            2
        }
        fn sample(&mut self, rng: &mut ChaCha8Rng, out: &mut [f64]) {
            for v in out {
                *v = rng.random_range(0.0..1.0);
            }
        }
        fn valid(&mut self, q: &[f64]) -> bool {
            self.checks += 1;
            Self::free(q)
        }
        /// Exact: the segment must stay in the square and miss the wall rectangle
        /// (Liang-Barsky clipping).
        fn motion_valid(&mut self, a: &[f64], b: &[f64]) -> bool {
            self.checks += 1;
            if !Self::free(b) {
                return false;
            }
            let d = [b[0] - a[0], b[1] - a[1]];
            let (mut t0, mut t1) = (0.0f64, 1.0f64);
            for (p, q) in [
                (-d[0], a[0] - 0.45),
                (d[0], 0.55 - a[0]),
                (-d[1], a[1] + 1.0),
                (d[1], 0.8 - a[1]),
            ] {
                if p == 0.0 {
                    if q < 0.0 {
                        return true;
                    }
                } else {
                    let r = q / p;
                    if p < 0.0 {
                        t0 = t0.max(r);
                    } else {
                        t1 = t1.min(r);
                    }
                }
            }
            t0 > t1
        }
    }

    fn dense_free(path: &[Vec<f64>]) -> bool {
        path.windows(2).all(|w| {
            (0..=1000).all(|k| {
                let t = k as f64 / 1000.0;
                Wall::free(&[
                    w[0][0] + (w[1][0] - w[0][0]) * t,
                    w[0][1] + (w[1][1] - w[0][1]) * t,
                ])
            })
        })
    }

    #[test]
    fn rrt_connect_goes_around_the_wall_and_smoothing_shortens_it() {
        let options = RrtOptions {
            max_step: 0.1,
            max_samples: 20_000,
            timeout: Duration::from_secs(10),
            try_direct: true,
        };
        for seed in 0..10 {
            let mut space = Wall { checks: 0 };
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let (start, goal) = ([0.2, 0.2], [0.8, 0.2]);
            let (path, stats) = rrt_connect(&mut space, &start, &goal, &options, &mut rng);
            let path = path.expect("a path exists");
            assert!(!stats.direct);
            assert_eq!(path.first().unwrap(), &start.to_vec());
            assert_eq!(path.last().unwrap(), &goal.to_vec());
            assert!(dense_free(&path), "seed {seed}: the path crosses the wall");
            for w in path.windows(2) {
                assert!(
                    distance(&w[0], &w[1]) <= 0.1 + 1e-12,
                    "edge longer than the step"
                );
            }
            // It must climb over the wall's top (y > 0.8).
            assert!(path.iter().any(|q| q[1] > 0.8));
            let before = path_length(&path);
            let smooth = shortcut(&mut space, path, 50, Duration::from_secs(5), &mut rng);
            let after = path_length(&smooth);
            assert!(
                dense_free(&smooth),
                "seed {seed}: the smoothed path crosses the wall"
            );
            assert!(after <= before + 1e-12);
            // The shortest path over the wall corners: 2 * hypot(0.25, 0.6) + 0.1 = 1.4.
            assert!(after >= 1.4 - 1e-9, "shorter than the optimum: {after}");
            assert!(after < 1.4 * 1.25, "seed {seed}: smoothing left {after}");
        }
    }

    #[test]
    fn a_visible_goal_is_one_edge_and_a_walled_in_goal_fails() {
        let options = RrtOptions {
            max_step: 0.1,
            max_samples: 2_000,
            timeout: Duration::from_secs(10),
            try_direct: true,
        };
        let mut space = Wall { checks: 0 };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (path, stats) = rrt_connect(&mut space, &[0.1, 0.9], &[0.9, 0.9], &options, &mut rng);
        assert_eq!(path.unwrap().len(), 2);
        assert!(stats.direct);

        /// A goal enclosed by a ring: unreachable.
        struct Ring;
        impl Space for Ring {
            fn dim(&self) -> usize {
                2
            }
            fn sample(&mut self, rng: &mut ChaCha8Rng, out: &mut [f64]) {
                for v in out {
                    *v = rng.random_range(0.0..1.0);
                }
            }
            fn valid(&mut self, q: &[f64]) -> bool {
                let r = ((q[0] - 0.5).powi(2) + (q[1] - 0.5).powi(2)).sqrt();
                !(0.2..=0.3).contains(&r)
            }
            fn motion_valid(&mut self, a: &[f64], b: &[f64]) -> bool {
                let n = (distance(a, b) / 0.005).ceil().max(1.0) as usize;
                (1..=n).all(|k| {
                    let t = k as f64 / n as f64;
                    self.valid(&[a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t])
                })
            }
        }
        let (path, stats) = rrt_connect(&mut Ring, &[0.05, 0.05], &[0.5, 0.5], &options, &mut rng);
        assert!(path.is_none());
        assert_eq!(stats.samples, 2_000);
    }
}
