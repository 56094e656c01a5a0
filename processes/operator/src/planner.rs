//! The planner-backed [`MotionExecutor`]: requests go to the motion planner's
//! request-response service `<prefix>/motion_planner/plan` with `FLAG_EXECUTE` (the planner
//! publishes the trajectory on `trajectory` for the arm driver); the motion counts as done
//! when the measured joints reach the trajectory's last point ([`MotionTracker`]).
//!
//! The service client lives on a worker thread with its own iceoryx2 node, so that planning
//! (up to `plan_timeout_ms`) never blocks the process's event loop and its heartbeat.

use std::sync::mpsc::{self, Receiver, Sender};
use std::time::{Duration, Instant};

use operator::executor::{MotionError, MotionExecutor, MotionGoal, MotionStatus, MotionTracker};
use shared_types::plan_service::{
    FLAG_EXECUTE, GOAL_GRASP, GOAL_JOINTS, PLAN_SERVICE, PlanRequest, PlanResponseHeader, STATUS_OK,
};
use shared_types::{MAX_JOINTS, Pose, TrajectoryPoint};
use transport::PipelineConfig;
use transport::service::{ServiceClient, service_name};

type PlanResult = Result<(PlanResponseHeader, Vec<TrajectoryPoint>), String>;

struct Job {
    id: u64,
    request: PlanRequest,
}

enum Current {
    Planning(u64),
    Moving(MotionTracker),
    /// The planner answered with a refusal: the arm did not move.
    Refused(String),
    Failed(String),
}

/// Moves the arm through the motion planner.
pub struct PlannerExecutor {
    jobs: Sender<Job>,
    results: Receiver<(u64, PlanResult)>,
    current: Option<Current>,
    next_id: u64,
    /// Robot joint indices of the trajectory's arm joints, in trajectory order.
    arm_joints: Vec<usize>,
    margin: Duration,
    tolerance: f64,
}

impl core::fmt::Debug for PlannerExecutor {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("PlannerExecutor")
            .field("next_id", &self.next_id)
            .field("arm_joints", &self.arm_joints)
            .finish_non_exhaustive()
    }
}

impl PlannerExecutor {
    /// Starts the worker thread on `pipeline`; `arm_joints` are the robot joint indices of the
    /// planner's arm joints (the chain to the flange).
    pub fn new(
        pipeline: &PipelineConfig,
        arm_joints: Vec<usize>,
        plan_timeout: Duration,
        margin: Duration,
        tolerance: f64,
    ) -> anyhow::Result<Self> {
        let (jobs, job_rx) = mpsc::channel::<Job>();
        let (res_tx, results) = mpsc::channel();
        let section = pipeline.pipeline.clone();
        let name = service_name(pipeline, PLAN_SERVICE);
        std::thread::Builder::new()
            .name("planner-client".into())
            .spawn(move || {
                let client = transport::create_node(&section, "operator_planner_client")
                    .map_err(|e| e.to_string())
                    .and_then(|node| {
                        ServiceClient::<PlanRequest, TrajectoryPoint, PlanResponseHeader>::create(
                            &node, name,
                        )
                        .map(|c| (node, c))
                        .map_err(|e| e.to_string())
                    });
                let mut points = Vec::new();
                for job in job_rx {
                    let result = match &client {
                        Ok((_node, c)) => c
                            .call(job.request, plan_timeout, &mut points)
                            .map(|h| (h, points.clone()))
                            .map_err(|e| e.to_string()),
                        Err(e) => Err(format!("the planning client could not be opened: {e}")),
                    };
                    if res_tx.send((job.id, result)).is_err() {
                        break;
                    }
                }
            })?;
        Ok(Self {
            jobs,
            results,
            current: None,
            next_id: 1,
            arm_joints,
            margin,
            tolerance,
        })
    }

    fn request(&self, goal: &MotionGoal, id: u64) -> Result<PlanRequest, MotionError> {
        let mut r = PlanRequest {
            request_id: id,
            goal_kind: GOAL_JOINTS,
            flags: FLAG_EXECUTE,
            joint_count: 0,
            reserved: 0,
            start_positions: [0.0; MAX_JOINTS],
            goal_positions: [0.0; MAX_JOINTS],
            base_from_tcp: Pose::IDENTITY,
            approach: [0.0; 3],
            width_m: 0.0,
        };
        match goal {
            MotionGoal::Joints(q) => {
                if self.arm_joints.len() > MAX_JOINTS {
                    return Err(MotionError(format!(
                        "{} arm joints exceed the message's {MAX_JOINTS}",
                        self.arm_joints.len()
                    )));
                }
                r.joint_count = self.arm_joints.len() as u32;
                for (k, &qi) in self.arm_joints.iter().enumerate() {
                    r.goal_positions[k] = *q.get(qi).ok_or_else(|| {
                        MotionError(format!("goal has {} joints, needs index {qi}", q.len()))
                    })?;
                }
            }
            MotionGoal::Grasp(c) => {
                r.goal_kind = GOAL_GRASP;
                r.base_from_tcp = c.base_from_grasp;
                r.approach = c.approach;
                r.width_m = c.width_m;
            }
        }
        Ok(r)
    }
}

impl MotionExecutor for PlannerExecutor {
    fn start(&mut self, goal: MotionGoal) -> Result<(), MotionError> {
        let id = self.next_id;
        self.next_id += 1;
        let request = self.request(&goal, id)?;
        self.jobs
            .send(Job { id, request })
            .map_err(|_| MotionError("the planning client thread has ended".into()))?;
        tracing::info!(id, ?goal, "planning request sent");
        self.current = Some(Current::Planning(id));
        Ok(())
    }

    fn poll(&mut self, now: Instant, arm_q: Option<&[f64]>) -> MotionStatus {
        while let Ok((id, result)) = self.results.try_recv() {
            if !matches!(self.current, Some(Current::Planning(p)) if p == id) {
                continue; // answer to a stopped request
            }
            self.current = Some(match result {
                Ok((h, points)) if h.status == STATUS_OK => match points.last() {
                    Some(last) => {
                        let goal = self
                            .arm_joints
                            .iter()
                            .enumerate()
                            .map(|(k, &qi)| (qi, last.position[k.min(MAX_JOINTS - 1)]))
                            .collect();
                        tracing::info!(
                            id,
                            trajectory = h.trajectory_id,
                            duration_s = h.duration_s,
                            points = h.point_count,
                            "trajectory planned and published"
                        );
                        Current::Moving(MotionTracker::new(
                            goal,
                            now,
                            Duration::from_secs_f64(h.duration_s.max(0.0)),
                            self.margin,
                            self.tolerance,
                        ))
                    }
                    None => Current::Failed("the planner answered an empty trajectory".into()),
                },
                Ok((h, _)) => Current::Refused(format!(
                    "the planner refused (status {}): {}",
                    h.status,
                    h.message.as_str()
                )),
                Err(e) => Current::Failed(e),
            });
        }
        match &self.current {
            None => MotionStatus::Idle,
            Some(Current::Planning(_)) => MotionStatus::Running,
            Some(Current::Moving(t)) => t.status(now, arm_q),
            Some(Current::Refused(w)) => MotionStatus::Refused(w.clone()),
            Some(Current::Failed(w)) => MotionStatus::Failed(w.clone()),
        }
    }

    fn stop(&mut self) {
        self.current = None;
    }
}
