//! Moving the arm for the procedure: the [`MotionExecutor`] trait (the planner-backed
//! implementation is wired in `main.rs`), the [`MotionTracker`] that decides when a published
//! trajectory has been carried out, and the [`Exploration`] sequencer that drives the camera
//! through the view poses in next-best-view order or in the order they were drawn
//! ([`ExplorationOrder`]).

use std::time::{Duration, Instant};

use shared_types::GraspCandidate;

use crate::config::ExplorationOrder;
use crate::nbv::{AreaGrid, RayFan, next_best_view};
use crate::procedure::Event;
use crate::views::ViewPose;

/// Where the arm should go.
#[derive(Debug, Clone, PartialEq)]
pub enum MotionGoal {
    /// A joint vector (robot joint order, as [`ViewPose::q`]).
    Joints(Vec<f64>),
    /// The planner's grasp sequence for a candidate.
    Grasp(Box<GraspCandidate>),
}

/// How the current motion stands.
#[derive(Debug, Clone, PartialEq)]
pub enum MotionStatus {
    /// No motion was started (or it was stopped).
    Idle,
    /// Planning or moving.
    Running,
    /// The goal was reached.
    Succeeded,
    /// The planner refused the goal: nothing moved (another goal may be tried).
    Refused(String),
    /// Planning or motion failed.
    Failed(String),
}

/// A motion could not be started at all (the planner is not reachable).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct MotionError(pub String);

/// Moves the arm. Calls return at once; [`MotionExecutor::poll`] reports progress.
pub trait MotionExecutor {
    /// Starts a motion to `goal` (replacing any running one).
    fn start(&mut self, goal: MotionGoal) -> Result<(), MotionError>;
    /// The motion's status; `arm_q` are the arm's latest measured joint positions (robot
    /// joint order), `None` before the first joint state.
    fn poll(&mut self, now: Instant, arm_q: Option<&[f64]>) -> MotionStatus;
    /// Forgets the running motion (the arm itself is stopped by the `Abort` command).
    fn stop(&mut self);
}

/// Decides when a trajectory is done: after its planned duration, once the measured joints
/// are within `tolerance` of its last point; failed when that has not happened `margin`
/// after the duration.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionTracker {
    /// The final joint positions, by robot joint index.
    pub goal: Vec<(usize, f64)>,
    /// When the trajectory should have ended.
    pub done_at: Instant,
    /// When it counts as failed.
    pub fail_at: Instant,
    /// Largest joint error at the goal, rad (or m).
    pub tolerance: f64,
}

impl MotionTracker {
    /// A tracker for a trajectory started at `start` lasting `duration`.
    pub fn new(
        goal: Vec<(usize, f64)>,
        start: Instant,
        duration: Duration,
        margin: Duration,
        tolerance: f64,
    ) -> Self {
        Self {
            goal,
            done_at: start + duration,
            fail_at: start + duration + margin,
            tolerance,
        }
    }

    /// The largest joint error of `q` from the goal.
    pub fn error(&self, q: &[f64]) -> f64 {
        self.goal
            .iter()
            .map(|&(i, g)| q.get(i).map_or(f64::INFINITY, |v| (v - g).abs()))
            .fold(0.0, f64::max)
    }

    /// The status at `now` with the measured joints `q`.
    pub fn status(&self, now: Instant, q: Option<&[f64]>) -> MotionStatus {
        let error = q.map_or(f64::INFINITY, |q| self.error(q));
        if now >= self.done_at && error <= self.tolerance {
            MotionStatus::Succeeded
        } else if now >= self.fail_at {
            MotionStatus::Failed(if q.is_none() {
                "no joint states from the arm".into()
            } else {
                format!(
                    "the arm did not reach the goal (joint error {error:.3} rad after the \
                     trajectory's end)"
                )
            })
        } else {
            MotionStatus::Running
        }
    }
}

/// Where the exploration stands.
#[derive(Debug, Clone, PartialEq)]
enum Stage {
    /// Choose the next view.
    Choose,
    /// Moving to view `usize`.
    Moving(usize),
    /// At a view, letting frames integrate until the instant.
    Settling(Instant),
    /// Finished or failed: nothing more to do.
    Over,
}

/// Drives the camera through the view poses: best information gain first
/// ([`ExplorationOrder::Nbv`]) or in the given order ([`ExplorationOrder::Random`]: the views
/// as drawn). Either way it ends when every view was chosen or, once `min_views` views were
/// reached, when the best remaining view's gain is below the threshold.
#[derive(Debug)]
pub struct Exploration {
    views: Vec<ViewPose>,
    visited: Vec<bool>,
    stage: Stage,
    fan: RayFan,
    order: ExplorationOrder,
    min_views: u32,
    min_gain: usize,
    settle: Duration,
    reached: u32,
    last_failure: Option<String>,
}

impl Exploration {
    /// An exploration of `views` over `grid`'s area in next-best-view order, with no minimum
    /// number of views (see [`Exploration::with_order`], [`Exploration::with_min_views`]);
    /// ends when every view was visited or the best remaining view would observe fewer than
    /// `min_gain_fraction` of the area's cells.
    pub fn new(
        views: Vec<ViewPose>,
        grid: &AreaGrid,
        fan: RayFan,
        min_gain_fraction: f64,
        settle: Duration,
    ) -> Self {
        let n = views.len();
        Self {
            views,
            visited: vec![false; n],
            stage: Stage::Choose,
            fan,
            order: ExplorationOrder::Nbv,
            min_views: 0,
            min_gain: ((grid.inside_count() as f64 * min_gain_fraction).ceil() as usize).max(1),
            settle,
            reached: 0,
            last_failure: None,
        }
    }

    /// Visits the views in `order`: by gain, or as given (`views` in the order drawn).
    pub fn with_order(mut self, order: ExplorationOrder) -> Self {
        self.order = order;
        self
    }

    /// The gain rule ends nothing before `n` views were reached.
    pub fn with_min_views(mut self, n: usize) -> Self {
        self.min_views = u32::try_from(n).unwrap_or(u32::MAX);
        self
    }

    /// The order of the visits.
    pub fn order(&self) -> ExplorationOrder {
        self.order
    }

    /// Views reached so far.
    pub fn reached(&self) -> u32 {
        self.reached
    }

    /// The views.
    pub fn views(&self) -> &[ViewPose] {
        &self.views
    }

    /// Which views were chosen already (moved to, reached or not).
    pub fn visited(&self) -> &[bool] {
        &self.visited
    }

    /// Index of the view being moved to.
    pub fn current(&self) -> Option<usize> {
        match self.stage {
            Stage::Moving(i) => Some(i),
            _ => None,
        }
    }

    /// Whether the exploration is over.
    pub fn is_over(&self) -> bool {
        self.stage == Stage::Over
    }

    /// Advances: starts motions on `executor`, returns the procedure events that happened.
    pub fn step(
        &mut self,
        now: Instant,
        grid: &mut AreaGrid,
        executor: &mut dyn MotionExecutor,
        arm_q: Option<&[f64]>,
    ) -> Vec<Event> {
        let mut events = Vec::new();
        loop {
            match self.stage.clone() {
                Stage::Over => return events,
                Stage::Settling(until) => {
                    if now < until {
                        return events;
                    }
                    self.stage = Stage::Choose;
                }
                Stage::Moving(i) => match executor.poll(now, arm_q) {
                    MotionStatus::Running => return events,
                    MotionStatus::Succeeded => {
                        self.reached += 1;
                        events.push(Event::ViewReached);
                        self.stage = Stage::Settling(now + self.settle);
                        return events;
                    }
                    status => {
                        let why = match status {
                            MotionStatus::Failed(w) | MotionStatus::Refused(w) => w,
                            _ => "the motion was stopped".to_string(),
                        };
                        tracing::warn!(view = self.views[i].index, %why, "view not reached");
                        self.last_failure = Some(why);
                        self.stage = Stage::Choose;
                    }
                },
                Stage::Choose => {
                    // The gain rule looks at the best remaining view in either order: a random
                    // order stops too when no view left would see enough.
                    let best = next_best_view(grid, &self.views, &self.visited, &self.fan);
                    let keep_going = self.reached < self.min_views;
                    let next = best
                        .filter(|&(_, gain)| keep_going || gain >= self.min_gain)
                        .map(|(i, gain)| match self.order {
                            ExplorationOrder::Nbv => (i, gain),
                            ExplorationOrder::Random => {
                                let first = self.visited.iter().position(|v| !v).unwrap_or(i);
                                (first, gain)
                            }
                        });
                    match next {
                        Some((i, _)) => {
                            self.visited[i] = true;
                            if let Err(e) =
                                executor.start(MotionGoal::Joints(self.views[i].q.clone()))
                            {
                                self.stage = Stage::Over;
                                events.push(Event::ExplorationFailed(e.0));
                                return events;
                            }
                            self.stage = Stage::Moving(i);
                            return events;
                        }
                        None => {
                            self.stage = Stage::Over;
                            if self.reached == 0 {
                                let why = self
                                    .last_failure
                                    .clone()
                                    .unwrap_or_else(|| "no view pose to go to".into());
                                events.push(Event::ExplorationFailed(format!(
                                    "no view could be reached: {why}"
                                )));
                            } else {
                                events.push(Event::ExplorationFinished);
                            }
                            return events;
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::procedure::AreaOfInterest;
    use crate::views::look_at;
    use nalgebra::{Point3, Vector3};

    /// Completes each motion after `polls` polls; fails the goals listed in `fail`.
    #[derive(Debug, Default)]
    struct FakeExecutor {
        started: Vec<MotionGoal>,
        polls_left: u32,
        polls: u32,
        fail: Vec<usize>,
        refuse: bool,
    }

    impl MotionExecutor for FakeExecutor {
        fn start(&mut self, goal: MotionGoal) -> Result<(), MotionError> {
            if self.refuse {
                return Err(MotionError("planner unreachable".into()));
            }
            self.started.push(goal);
            self.polls_left = self.polls;
            Ok(())
        }
        fn poll(&mut self, _now: Instant, _q: Option<&[f64]>) -> MotionStatus {
            if self.started.is_empty() {
                return MotionStatus::Idle;
            }
            if self.polls_left > 0 {
                self.polls_left -= 1;
                return MotionStatus::Running;
            }
            if self.fail.contains(&(self.started.len() - 1)) {
                MotionStatus::Failed("no path".into())
            } else {
                MotionStatus::Succeeded
            }
        }
        fn stop(&mut self) {}
    }

    const AOI: AreaOfInterest = AreaOfInterest {
        center_m: [0.5, 0.0, 0.0],
        radius_m: 0.1,
    };

    fn views() -> Vec<ViewPose> {
        let c = Point3::from(AOI.center_m);
        [
            Point3::new(0.5, 0.0, 0.5),
            Point3::new(0.5, 0.5, 0.05),
            Point3::new(0.0, 0.0, 0.05),
        ]
        .into_iter()
        .enumerate()
        .map(|(i, eye)| ViewPose {
            index: i,
            world_from_camera: look_at(eye, c, Vector3::z(), 0.0),
            q: vec![i as f64; 3],
        })
        .collect()
    }

    fn fan() -> RayFan {
        RayFan {
            fov_rad: [1.0, 0.8],
            rays: [16, 12],
            max_range_m: 2.0,
        }
    }

    #[test]
    fn tracker_waits_for_duration_and_position() {
        let t0 = Instant::now();
        let tr = MotionTracker::new(
            vec![(0, 1.0), (2, -0.5)],
            t0,
            Duration::from_millis(100),
            Duration::from_millis(100),
            0.01,
        );
        let at = |ms| t0 + Duration::from_millis(ms);
        assert_eq!(
            tr.status(at(50), Some(&[1.0, 9.0, -0.5])),
            MotionStatus::Running
        );
        assert_eq!(
            tr.status(at(120), Some(&[1.0, 9.0, -0.5])),
            MotionStatus::Succeeded
        );
        assert_eq!(
            tr.status(at(150), Some(&[0.9, 0.0, -0.5])),
            MotionStatus::Running
        );
        match tr.status(at(201), Some(&[0.9, 0.0, -0.5])) {
            MotionStatus::Failed(w) => assert!(w.contains("0.100 rad"), "{w}"),
            s => panic!("{s:?}"),
        }
        match tr.status(at(201), None) {
            MotionStatus::Failed(w) => assert!(w.contains("no joint states")),
            s => panic!("{s:?}"),
        }
    }

    #[test]
    fn exploration_visits_views_and_finishes() {
        let mut grid = AreaGrid::new(&AOI, 0.02);
        let mut ex = Exploration::new(views(), &grid, fan(), 0.0, Duration::ZERO);
        let mut exec = FakeExecutor {
            polls: 1,
            ..Default::default()
        };
        let mut events = Vec::new();
        let now = Instant::now();
        for _ in 0..50 {
            events.extend(ex.step(now, &mut grid, &mut exec, None));
            if ex.is_over() {
                break;
            }
        }
        assert!(ex.is_over());
        // With nothing integrated every view keeps its gain: all three are visited.
        assert_eq!(exec.started.len(), 3);
        assert_eq!(
            events,
            vec![
                Event::ViewReached,
                Event::ViewReached,
                Event::ViewReached,
                Event::ExplorationFinished
            ]
        );
        // Each view once.
        let mut qs: Vec<f64> = exec
            .started
            .iter()
            .map(|g| match g {
                MotionGoal::Joints(q) => q[0],
                _ => panic!(),
            })
            .collect();
        qs.sort_by(f64::total_cmp);
        assert_eq!(qs, vec![0.0, 1.0, 2.0]);
    }

    fn joint_goals(exec: &FakeExecutor) -> Vec<f64> {
        exec.started
            .iter()
            .map(|g| match g {
                MotionGoal::Joints(q) => q[0],
                _ => panic!(),
            })
            .collect()
    }

    fn run_to_end(
        ex: &mut Exploration,
        grid: &mut AreaGrid,
        exec: &mut FakeExecutor,
    ) -> Vec<Event> {
        let mut events = Vec::new();
        for _ in 0..50 {
            events.extend(ex.step(Instant::now(), grid, exec, None));
            if ex.is_over() {
                break;
            }
        }
        assert!(ex.is_over());
        events
    }

    /// Views 0 and 1 look at the area; view 2 looks away from it (no gain ever).
    fn views_one_looking_away() -> Vec<ViewPose> {
        let mut v = views();
        v[2].world_from_camera = look_at(
            Point3::new(0.5, 0.0, 0.5),
            Point3::new(0.5, 0.0, 1.5),
            Vector3::z(),
            0.0,
        );
        // Listed first: the random order (as drawn) takes it first, NBV last.
        v.rotate_right(1);
        v
    }

    #[test]
    fn random_order_visits_the_views_as_drawn() {
        let mut grid = AreaGrid::new(&AOI, 0.02);
        let views = views_one_looking_away();
        let mut ex = Exploration::new(views, &grid, fan(), 0.0, Duration::ZERO)
            .with_order(ExplorationOrder::Random);
        assert_eq!(ex.order(), ExplorationOrder::Random);
        let mut exec = FakeExecutor::default();
        let events = run_to_end(&mut ex, &mut grid, &mut exec);
        // As listed, the useless view included; all three reached.
        assert_eq!(joint_goals(&exec), vec![2.0, 0.0, 1.0]);
        assert_eq!(ex.reached(), 3);
        assert_eq!(events.last(), Some(&Event::ExplorationFinished));
    }

    #[test]
    fn nbv_order_takes_the_useful_views_first() {
        let mut grid = AreaGrid::new(&AOI, 0.02);
        let views = views_one_looking_away();
        let mut ex = Exploration::new(views, &grid, fan(), 0.0, Duration::ZERO)
            .with_order(ExplorationOrder::Nbv)
            .with_min_views(3);
        let mut exec = FakeExecutor::default();
        run_to_end(&mut ex, &mut grid, &mut exec);
        // The view looking away has the smallest gain (0): visited last, and only because of
        // min_views.
        let goals = joint_goals(&exec);
        assert_eq!(goals.len(), 3);
        assert_eq!(goals[2], 2.0, "{goals:?}");
    }

    #[test]
    fn min_views_overrides_the_gain_rule() {
        // A threshold no view reaches: without min_views nothing is visited (see
        // `exploration_stops_when_gain_is_too_small`); with min_views = 2 exactly two.
        for order in [ExplorationOrder::Nbv, ExplorationOrder::Random] {
            let mut grid = AreaGrid::new(&AOI, 0.02);
            let mut ex = Exploration::new(views(), &grid, fan(), 1.0, Duration::ZERO)
                .with_order(order)
                .with_min_views(2);
            let mut exec = FakeExecutor::default();
            let events = run_to_end(&mut ex, &mut grid, &mut exec);
            assert_eq!(exec.started.len(), 2, "{order:?}");
            assert_eq!(
                events,
                vec![
                    Event::ViewReached,
                    Event::ViewReached,
                    Event::ExplorationFinished
                ]
            );
        }
        // Counted in views reached: a failed view does not count, the next one is taken.
        let mut grid = AreaGrid::new(&AOI, 0.02);
        let mut ex = Exploration::new(views(), &grid, fan(), 1.0, Duration::ZERO)
            .with_order(ExplorationOrder::Random)
            .with_min_views(2);
        let mut exec = FakeExecutor {
            fail: vec![0],
            ..Default::default()
        };
        run_to_end(&mut ex, &mut grid, &mut exec);
        assert_eq!(joint_goals(&exec), vec![0.0, 1.0, 2.0]);
        assert_eq!(ex.reached(), 2);
        // More than there are views: every view once, then finished.
        let mut grid = AreaGrid::new(&AOI, 0.02);
        let mut ex = Exploration::new(views(), &grid, fan(), 1.0, Duration::ZERO).with_min_views(9);
        let mut exec = FakeExecutor::default();
        let events = run_to_end(&mut ex, &mut grid, &mut exec);
        assert_eq!(exec.started.len(), 3);
        assert_eq!(events.last(), Some(&Event::ExplorationFinished));
    }

    #[test]
    fn the_gain_rule_ends_a_random_order_after_min_views() {
        // Only the views looking away remain after the first: their gain is 0 < threshold.
        let mut grid = AreaGrid::new(&AOI, 0.02);
        let c = Point3::from(AOI.center_m);
        let away = |i: usize| ViewPose {
            index: i,
            world_from_camera: look_at(
                Point3::new(0.5, 0.0, 0.5),
                Point3::new(0.5, 0.0, 1.5),
                Vector3::z(),
                0.0,
            ),
            q: vec![i as f64; 3],
        };
        let views = vec![
            ViewPose {
                index: 0,
                world_from_camera: look_at(Point3::new(0.5, 0.0, 0.5), c, Vector3::z(), 0.0),
                q: vec![0.0; 3],
            },
            away(1),
            away(2),
        ];
        let mut ex = Exploration::new(views, &grid, fan(), 0.01, Duration::ZERO)
            .with_order(ExplorationOrder::Random)
            .with_min_views(1);
        let mut exec = FakeExecutor::default();
        let events = run_to_end(&mut ex, &mut grid, &mut exec);
        assert_eq!(joint_goals(&exec), vec![0.0]);
        assert_eq!(events.last(), Some(&Event::ExplorationFinished));
    }

    #[test]
    fn exploration_stops_when_gain_is_too_small() {
        let mut grid = AreaGrid::new(&AOI, 0.02);
        // Demand more than any view can see: the first choice already ends it.
        let mut ex = Exploration::new(views(), &grid, fan(), 1.0, Duration::ZERO);
        let mut exec = FakeExecutor::default();
        let ev = ex.step(Instant::now(), &mut grid, &mut exec, None);
        assert!(
            matches!(&ev[..], [Event::ExplorationFailed(w)] if w.contains("no view could be reached"))
        );
        assert!(exec.started.is_empty());
    }

    #[test]
    fn failed_views_are_skipped_and_all_failing_fails() {
        let mut grid = AreaGrid::new(&AOI, 0.02);
        let mut ex = Exploration::new(views(), &grid, fan(), 0.0, Duration::ZERO);
        let mut exec = FakeExecutor {
            fail: vec![0],
            ..Default::default()
        };
        let mut events = Vec::new();
        for _ in 0..20 {
            events.extend(ex.step(Instant::now(), &mut grid, &mut exec, None));
        }
        assert_eq!(exec.started.len(), 3);
        assert_eq!(
            events.iter().filter(|e| **e == Event::ViewReached).count(),
            2
        );
        assert_eq!(events.last(), Some(&Event::ExplorationFinished));

        let mut grid = AreaGrid::new(&AOI, 0.02);
        let mut ex = Exploration::new(views(), &grid, fan(), 0.0, Duration::ZERO);
        let mut exec = FakeExecutor {
            fail: vec![0, 1, 2],
            ..Default::default()
        };
        let mut events = Vec::new();
        for _ in 0..20 {
            events.extend(ex.step(Instant::now(), &mut grid, &mut exec, None));
        }
        assert!(
            matches!(events.last(), Some(Event::ExplorationFailed(w)) if w.contains("no path")),
            "{events:?}"
        );
    }

    #[test]
    fn unreachable_planner_fails_at_once() {
        let mut grid = AreaGrid::new(&AOI, 0.02);
        let mut ex = Exploration::new(views(), &grid, fan(), 0.0, Duration::ZERO);
        let mut exec = FakeExecutor {
            refuse: true,
            ..Default::default()
        };
        let ev = ex.step(Instant::now(), &mut grid, &mut exec, None);
        assert_eq!(
            ev,
            vec![Event::ExplorationFailed("planner unreachable".into())]
        );
        assert!(ex.is_over());
    }

    #[test]
    fn settling_delays_the_next_view() {
        let mut grid = AreaGrid::new(&AOI, 0.02);
        let mut ex = Exploration::new(views(), &grid, fan(), 0.0, Duration::from_millis(100));
        let mut exec = FakeExecutor::default();
        let t0 = Instant::now();
        ex.step(t0, &mut grid, &mut exec, None); // start view 1
        let ev = ex.step(t0, &mut grid, &mut exec, None); // reached
        assert_eq!(ev, vec![Event::ViewReached]);
        ex.step(t0 + Duration::from_millis(50), &mut grid, &mut exec, None);
        assert_eq!(exec.started.len(), 1);
        ex.step(t0 + Duration::from_millis(150), &mut grid, &mut exec, None);
        assert_eq!(exec.started.len(), 2);
    }
}
