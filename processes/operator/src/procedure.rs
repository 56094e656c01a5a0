//! The grasping procedure as a state machine: plain code, no I/O.
//!
//! The operator's commands ([`Command`]) and what the pipeline reports ([`Event`]) drive the
//! [`Phase`]s:
//!
//! ```text
//! idle ──aoi──▶ exploring ──finished──▶ segmented ──select──▶ selected ──candidates──▶ candidates_ready
//!                  │  └─failed/abort─▶ failed                    ▲  select (another)      │ execute
//!                  │                                              └───────────────────────┤
//!                  ▼                                                                      ▼
//!               failed ◀──────────────────────── failed/abort ─────────────────────── executing ──finished──▶ done
//! ```
//!
//! Rules, in words (each has a unit test below):
//!
//! - `aoi` (place the area of interest and explore it) is accepted whenever the arm does not
//!   move for the procedure (not while `exploring` or `executing`); it drops any selection.
//! - `select` needs a map: accepted in `segmented`, `selected`, `candidates_ready`, `done`
//!   and `failed` when the segment is in the latest segment table.
//! - `execute` needs ranked candidates: accepted only in `candidates_ready` with at least one
//!   candidate and an existing rank.
//! - `abort` is never refused: it stops the arm; during `exploring` or `executing` the
//!   procedure goes to `failed` ("aborted by the operator"), otherwise the phase stays.
//! - `reset` (forget map, area and selection) is refused while the arm moves (abort first).
//!
//! A refused command changes nothing and returns a [`Refusal`] that says what would fit.
//! An accepted command returns the [`Effect`]s the process must carry out (publish an
//! `OperatorCommand`, start or stop motion), in order.

use std::collections::BTreeSet;

use shared_types::OperatorCommandKind;

pub use shared_types::ProcedurePhase as Phase;

/// The area of interest: a sphere in the world frame.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AreaOfInterest {
    /// Centre, metres, world frame.
    pub center_m: [f64; 3],
    /// Radius, metres.
    pub radius_m: f64,
}

/// A command of the operator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Place the area of interest and explore it.
    SetAreaOfInterest(AreaOfInterest),
    /// Select a map segment as the object to grasp.
    Select {
        /// Map segment id (never 0).
        segment_id: u32,
    },
    /// Execute a ranked candidate of the selected segment.
    Execute {
        /// Rank of the candidate, 0 = best.
        rank: u32,
    },
    /// Stop the arm now.
    Abort,
    /// Forget map, area and selection; back to idle.
    Reset,
}

impl Command {
    /// The verb used in messages and the JSON API.
    pub fn verb(&self) -> &'static str {
        match self {
            Command::SetAreaOfInterest(_) => "aoi",
            Command::Select { .. } => "select",
            Command::Execute { .. } => "execute",
            Command::Abort => "abort",
            Command::Reset => "reset",
        }
    }
}

/// Something the pipeline reports to the procedure.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// The exploration's view poses are planned: `total` feasible ones.
    ExplorationPlanned {
        /// Number of views.
        total: u32,
    },
    /// The camera reached one more view pose.
    ViewReached,
    /// Every view was visited, or the area holds no more unknown space worth a view.
    ExplorationFinished,
    /// Exploration cannot go on (no feasible view, planning or motion failed).
    ExplorationFailed(String),
    /// Fusion's latest segment table: the ids of the map's segments.
    Segments(Vec<u32>),
    /// Grasp detection answered for a segment with `count` ranked candidates.
    Candidates {
        /// The segment the candidates are for.
        segment_id: u32,
        /// Valid candidates (0: none found).
        count: u32,
    },
    /// The planner refused the grasp being executed (nothing moved): the procedure falls
    /// back to the next ranked candidate, if any is left within its attempts.
    PlanRefused(String),
    /// No candidates arrived in time after a selection.
    CandidatesTimedOut(String),
    /// The grasp was executed.
    ExecutionFinished,
    /// Execution failed.
    ExecutionFailed(String),
}

/// What the process must do after an accepted command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Effect {
    /// Publish an `OperatorCommand` of this kind on `operator_commands`.
    Publish {
        /// The command kind.
        kind: OperatorCommandKind,
        /// With `SelectSegment`: the segment.
        segment_id: u32,
        /// With `SetAreaOfInterest`: the area.
        aoi: Option<AreaOfInterest>,
    },
    /// Plan the view poses of the area and move the camera through them.
    StartExploration(AreaOfInterest),
    /// Stop any motion the procedure started (cancel pending plans).
    StopMotion,
    /// Plan and execute candidate `rank` of `segment_id` (also the fallback after a
    /// refused plan, from [`Procedure::plan_refused`]).
    StartExecution {
        /// The selected segment.
        segment_id: u32,
        /// The candidate's rank.
        rank: u32,
    },
}

/// A command that does not fit the procedure's state (or has bad arguments).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("cannot {command} while {phase}: {reason}")]
pub struct Refusal {
    /// The refused command's verb.
    pub command: &'static str,
    /// The phase it was refused in.
    pub phase: Phase,
    /// Why, and what would fit instead.
    pub reason: String,
}

/// Bounds of an acceptable area of interest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AoiLimits {
    /// Smallest radius, metres.
    pub min_radius_m: f64,
    /// Largest radius, metres.
    pub max_radius_m: f64,
    /// Largest distance of the centre from the world origin (the robot base), metres.
    pub max_distance_m: f64,
}

impl Default for AoiLimits {
    fn default() -> Self {
        Self {
            min_radius_m: 0.03,
            max_radius_m: 0.5,
            max_distance_m: 1.5,
        }
    }
}

/// The procedure's state, serialisable for the API.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ProcedureSnapshot {
    /// The phase.
    pub phase: Phase,
    /// The area of interest, if set.
    pub aoi: Option<AreaOfInterest>,
    /// The selected segment, if any.
    pub selected_segment: Option<u32>,
    /// Ranked candidates of the selected segment, once they arrived.
    pub candidate_count: Option<u32>,
    /// Rank being or last executed.
    pub executing_rank: Option<u32>,
    /// Views reached.
    pub views_done: u32,
    /// Views planned.
    pub views_total: u32,
    /// Segments of the latest table.
    pub segment_count: usize,
    /// Last accepted command's id.
    pub last_command_id: u64,
    /// Detail line (failure reason, what it waits for).
    pub detail: String,
}

/// The procedure.
#[derive(Debug, Clone)]
pub struct Procedure {
    phase: Phase,
    limits: AoiLimits,
    aoi: Option<AreaOfInterest>,
    segments: BTreeSet<u32>,
    selected: Option<u32>,
    candidates: Option<u32>,
    executing_rank: Option<u32>,
    /// Candidates planned in the current execution (fallbacks included).
    attempts: u32,
    views_done: u32,
    views_total: u32,
    last_command_id: u64,
    detail: String,
}

fn publish(kind: OperatorCommandKind) -> Effect {
    Effect::Publish {
        kind,
        segment_id: 0,
        aoi: None,
    }
}

impl Procedure {
    /// A procedure in `idle`.
    pub fn new(limits: AoiLimits) -> Self {
        Self {
            phase: Phase::Idle,
            limits,
            aoi: None,
            segments: BTreeSet::new(),
            selected: None,
            candidates: None,
            executing_rank: None,
            attempts: 0,
            views_done: 0,
            views_total: 0,
            last_command_id: 0,
            detail: "place the area of interest".into(),
        }
    }

    /// The phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The area of interest.
    pub fn aoi(&self) -> Option<AreaOfInterest> {
        self.aoi
    }

    /// The selected segment.
    pub fn selected(&self) -> Option<u32> {
        self.selected
    }

    /// The detail line.
    pub fn detail(&self) -> &str {
        &self.detail
    }

    /// The state for the API.
    pub fn snapshot(&self) -> ProcedureSnapshot {
        ProcedureSnapshot {
            phase: self.phase,
            aoi: self.aoi,
            selected_segment: self.selected,
            candidate_count: self.candidates,
            executing_rank: self.executing_rank,
            views_done: self.views_done,
            views_total: self.views_total,
            segment_count: self.segments.len(),
            last_command_id: self.last_command_id,
            detail: self.detail.clone(),
        }
    }

    /// Fills the published message (all but the header's sequence).
    pub fn fill_message(&self, m: &mut shared_types::ProcedureState, unknown_fraction: f64) {
        m.phase = self.phase as u32;
        m.selected_segment = self.selected.unwrap_or(0);
        m.last_command_id = self.last_command_id;
        m.aoi_center_m = self.aoi.map_or([0.0; 3], |a| a.center_m);
        m.aoi_radius_m = self.aoi.map_or(0.0, |a| a.radius_m);
        m.views_done = self.views_done;
        m.views_total = self.views_total;
        m.candidate_count = self.candidates.unwrap_or(0);
        m.executing_rank = self.executing_rank.unwrap_or(0);
        m.unknown_fraction = unknown_fraction;
        m.detail = shared_types::Text::truncating(&self.detail);
    }

    fn refuse(&self, command: &Command, reason: impl Into<String>) -> Refusal {
        Refusal {
            command: command.verb(),
            phase: self.phase,
            reason: reason.into(),
        }
    }

    fn moving_reason(&self) -> String {
        match self.phase {
            Phase::Exploring => "the arm is exploring the area; abort first".into(),
            _ => "the arm is executing a grasp; abort first".into(),
        }
    }

    fn check_aoi(&self, cmd: &Command, a: &AreaOfInterest) -> Result<(), Refusal> {
        if a.center_m.iter().any(|v| !v.is_finite()) || !a.radius_m.is_finite() {
            return Err(self.refuse(cmd, "the centre and radius must be finite numbers"));
        }
        let l = &self.limits;
        if a.radius_m < l.min_radius_m || a.radius_m > l.max_radius_m {
            return Err(self.refuse(
                cmd,
                format!(
                    "radius {} m is outside [{}, {}] m",
                    a.radius_m, l.min_radius_m, l.max_radius_m
                ),
            ));
        }
        let d = a.center_m.iter().map(|v| v * v).sum::<f64>().sqrt();
        if d > l.max_distance_m {
            return Err(self.refuse(
                cmd,
                format!(
                    "the centre is {d:.3} m from the robot base, beyond the {} m limit",
                    l.max_distance_m
                ),
            ));
        }
        Ok(())
    }

    /// Applies an operator command with id `command_id`: the effects to carry out, or why it
    /// was refused (then nothing changed).
    pub fn command(&mut self, command_id: u64, cmd: Command) -> Result<Vec<Effect>, Refusal> {
        let effects = match cmd {
            Command::SetAreaOfInterest(a) => {
                if self.phase.arm_moving() {
                    return Err(self.refuse(&cmd, self.moving_reason()));
                }
                self.check_aoi(&cmd, &a)?;
                self.aoi = Some(a);
                self.selected = None;
                self.candidates = None;
                self.executing_rank = None;
                self.views_done = 0;
                self.views_total = 0;
                self.phase = Phase::Exploring;
                self.detail = "planning the view poses".into();
                vec![
                    Effect::Publish {
                        kind: OperatorCommandKind::SetAreaOfInterest,
                        segment_id: 0,
                        aoi: Some(a),
                    },
                    Effect::StartExploration(a),
                ]
            }
            Command::Select { segment_id } => {
                match self.phase {
                    Phase::Idle => {
                        return Err(self.refuse(
                            &cmd,
                            "there is no map yet: place the area of interest first",
                        ));
                    }
                    Phase::Exploring => {
                        return Err(self.refuse(
                            &cmd,
                            "wait until the exploration has finished (or abort it)",
                        ));
                    }
                    Phase::Executing => return Err(self.refuse(&cmd, self.moving_reason())),
                    _ => {}
                }
                if segment_id == 0 {
                    return Err(self.refuse(&cmd, "segment 0 is the unlabelled space"));
                }
                if !self.segments.contains(&segment_id) {
                    let known: Vec<String> =
                        self.segments.iter().take(20).map(u32::to_string).collect();
                    let known = if known.is_empty() {
                        "the map has no segments".to_string()
                    } else {
                        format!("known: {}", known.join(", "))
                    };
                    return Err(self.refuse(
                        &cmd,
                        format!("segment {segment_id} is not in the map ({known})"),
                    ));
                }
                self.selected = Some(segment_id);
                self.candidates = None;
                self.executing_rank = None;
                self.phase = Phase::Selected;
                self.detail = format!("waiting for grasp candidates of segment {segment_id}");
                vec![Effect::Publish {
                    kind: OperatorCommandKind::SelectSegment,
                    segment_id,
                    aoi: None,
                }]
            }
            Command::Execute { rank } => {
                let segment_id = match (self.phase, self.selected, self.candidates) {
                    (Phase::CandidatesReady, Some(s), Some(n)) => {
                        if n == 0 {
                            return Err(self.refuse(
                                &cmd,
                                format!(
                                    "grasp detection found no valid grasp for segment {s}; \
                                     select another segment"
                                ),
                            ));
                        }
                        if rank >= n {
                            return Err(self.refuse(
                                &cmd,
                                format!("there is no candidate of rank {rank} ({n} candidates)"),
                            ));
                        }
                        s
                    }
                    (Phase::Selected, Some(s), _) => {
                        return Err(self.refuse(
                            &cmd,
                            format!("the grasp candidates of segment {s} are not ready yet"),
                        ));
                    }
                    (Phase::Executing, _, _) => {
                        return Err(self.refuse(&cmd, "a grasp is already being executed"));
                    }
                    (Phase::Exploring, _, _) => {
                        return Err(self.refuse(&cmd, self.moving_reason()));
                    }
                    _ => {
                        return Err(self.refuse(&cmd, "no segment is selected: select one first"));
                    }
                };
                self.executing_rank = Some(rank);
                self.attempts = 0;
                self.phase = Phase::Executing;
                self.detail = format!("executing candidate {rank} of segment {segment_id}");
                vec![
                    publish(OperatorCommandKind::Execute),
                    Effect::StartExecution { segment_id, rank },
                ]
            }
            Command::Abort => {
                match self.phase {
                    Phase::Exploring => {
                        self.phase = Phase::Failed;
                        self.detail = "exploration aborted by the operator".into();
                    }
                    Phase::Executing => {
                        self.phase = Phase::Failed;
                        self.detail = "execution aborted by the operator".into();
                    }
                    _ => {}
                }
                vec![publish(OperatorCommandKind::Abort), Effect::StopMotion]
            }
            Command::Reset => {
                if self.phase.arm_moving() {
                    return Err(self.refuse(&cmd, self.moving_reason()));
                }
                self.phase = Phase::Idle;
                self.aoi = None;
                self.segments.clear();
                self.selected = None;
                self.candidates = None;
                self.executing_rank = None;
                self.views_done = 0;
                self.views_total = 0;
                self.detail = "place the area of interest".into();
                vec![publish(OperatorCommandKind::Reset)]
            }
        };
        self.last_command_id = command_id;
        Ok(effects)
    }

    /// The planner refused the candidate being executed (`why`; nothing moved). With
    /// another ranked candidate left and fewer than `max_attempts` tried, the procedure
    /// stays `executing` with the next rank and returns the [`Effect::StartExecution`] for
    /// it; otherwise it fails, saying how many were tried and the last reason.
    pub fn plan_refused(&mut self, why: &str, max_attempts: u32) -> Option<Effect> {
        if self.phase != Phase::Executing {
            return None;
        }
        let (Some(segment_id), Some(rank), Some(n)) =
            (self.selected, self.executing_rank, self.candidates)
        else {
            self.event(Event::PlanRefused(why.to_string()));
            return None;
        };
        self.attempts += 1;
        let next = rank + 1;
        if next < n && self.attempts < max_attempts.max(1) {
            self.executing_rank = Some(next);
            self.detail = format!(
                "executing candidate {next} of segment {segment_id} (candidate {rank} could not be planned: {why})"
            );
            Some(Effect::StartExecution {
                segment_id,
                rank: next,
            })
        } else {
            let tried = self.attempts;
            self.event(Event::PlanRefused(format!(
                "{tried} candidate(s) tried, none could be planned; last (candidate {rank}): {why}"
            )));
            None
        }
    }

    /// Applies a pipeline event; returns whether it changed the phase or progress (a stale
    /// event, e.g. candidates for a segment no longer selected, is ignored).
    pub fn event(&mut self, event: Event) -> bool {
        match event {
            Event::Segments(ids) => {
                let new: BTreeSet<u32> = ids.into_iter().filter(|&i| i != 0).collect();
                let changed = new != self.segments;
                self.segments = new;
                changed
            }
            Event::ExplorationPlanned { total } if self.phase == Phase::Exploring => {
                self.views_total = total;
                self.detail = format!("exploring: view 1 of {total}");
                true
            }
            Event::ViewReached if self.phase == Phase::Exploring => {
                self.views_done += 1;
                self.detail = format!(
                    "exploring: {} of {} views reached",
                    self.views_done, self.views_total
                );
                true
            }
            Event::ExplorationFinished if self.phase == Phase::Exploring => {
                if self.segments.is_empty() {
                    self.phase = Phase::Failed;
                    self.detail = "exploration finished but the map has no segments".into();
                } else {
                    self.phase = Phase::Segmented;
                    self.detail = format!(
                        "{} segments: click the object to grasp",
                        self.segments.len()
                    );
                }
                true
            }
            Event::ExplorationFailed(why) if self.phase == Phase::Exploring => {
                self.phase = Phase::Failed;
                self.detail = format!("exploration failed: {why}");
                true
            }
            Event::Candidates { segment_id, count }
                if matches!(self.phase, Phase::Selected | Phase::CandidatesReady)
                    && self.selected == Some(segment_id) =>
            {
                self.phase = Phase::CandidatesReady;
                self.candidates = Some(count);
                self.detail = if count == 0 {
                    format!("no valid grasp for segment {segment_id}: select another segment")
                } else {
                    format!("{count} ranked grasps for segment {segment_id}: confirm to execute")
                };
                true
            }
            Event::PlanRefused(why) if self.phase == Phase::Executing => {
                // Only through `plan_refused`, which also says what to start next.
                self.phase = Phase::Failed;
                self.detail = format!("execution failed: {why}");
                true
            }
            Event::CandidatesTimedOut(why) if self.phase == Phase::Selected => {
                self.phase = Phase::Failed;
                self.detail = format!("no grasp candidates: {why}");
                true
            }
            Event::ExecutionFinished if self.phase == Phase::Executing => {
                self.phase = Phase::Done;
                self.detail = "grasp executed".into();
                true
            }
            Event::ExecutionFailed(why) if self.phase == Phase::Executing => {
                self.phase = Phase::Failed;
                self.detail = format!("execution failed: {why}");
                true
            }
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const AOI: AreaOfInterest = AreaOfInterest {
        center_m: [0.6, 0.0, 0.05],
        radius_m: 0.15,
    };

    fn fresh() -> Procedure {
        Procedure::new(AoiLimits::default())
    }

    fn aoi() -> Command {
        Command::SetAreaOfInterest(AOI)
    }

    /// A procedure driven into `phase` by the normal path.
    fn at(phase: Phase) -> Procedure {
        let mut p = fresh();
        if phase == Phase::Idle {
            return p;
        }
        p.command(1, aoi()).unwrap();
        p.event(Event::Segments(vec![3, 5]));
        match phase {
            Phase::Exploring => return p,
            Phase::Failed => {
                p.event(Event::ExplorationFailed("test".into()));
                return p;
            }
            _ => {}
        }
        p.event(Event::ExplorationFinished);
        if phase == Phase::Segmented {
            return p;
        }
        p.command(2, Command::Select { segment_id: 5 }).unwrap();
        if phase == Phase::Selected {
            return p;
        }
        p.event(Event::Candidates {
            segment_id: 5,
            count: 3,
        });
        if phase == Phase::CandidatesReady {
            return p;
        }
        p.command(3, Command::Execute { rank: 0 }).unwrap();
        if phase == Phase::Executing {
            return p;
        }
        p.event(Event::ExecutionFinished);
        assert_eq!(p.phase(), Phase::Done);
        p
    }

    fn refused(p: &mut Procedure, cmd: Command, needle: &str) -> Refusal {
        let before = format!("{:?}", p.snapshot());
        let r = p.command(99, cmd).unwrap_err();
        assert!(
            r.reason.contains(needle),
            "refusal {r} does not mention {needle:?}"
        );
        assert_eq!(
            before,
            format!("{:?}", p.snapshot()),
            "a refusal changed state"
        );
        r
    }

    #[test]
    fn every_phase_is_reachable() {
        for phase in Phase::ALL {
            assert_eq!(at(phase).phase(), phase);
        }
    }

    #[test]
    fn aoi_starts_exploration_from_every_resting_phase() {
        for phase in [
            Phase::Idle,
            Phase::Segmented,
            Phase::Selected,
            Phase::CandidatesReady,
            Phase::Done,
            Phase::Failed,
        ] {
            let mut p = at(phase);
            let effects = p.command(10, aoi()).unwrap();
            assert_eq!(p.phase(), Phase::Exploring, "from {phase}");
            assert_eq!(p.selected(), None);
            assert_eq!(
                effects,
                vec![
                    Effect::Publish {
                        kind: OperatorCommandKind::SetAreaOfInterest,
                        segment_id: 0,
                        aoi: Some(AOI)
                    },
                    Effect::StartExploration(AOI)
                ]
            );
            assert_eq!(p.snapshot().last_command_id, 10);
        }
    }

    #[test]
    fn aoi_refused_while_moving() {
        let r = refused(&mut at(Phase::Exploring), aoi(), "abort first");
        assert_eq!(
            r.to_string().split(':').next().unwrap(),
            "cannot aoi while exploring"
        );
        refused(&mut at(Phase::Executing), aoi(), "executing a grasp");
    }

    #[test]
    fn aoi_refused_with_bad_arguments() {
        let mut p = fresh();
        let bad = |c: [f64; 3], r: f64| {
            Command::SetAreaOfInterest(AreaOfInterest {
                center_m: c,
                radius_m: r,
            })
        };
        refused(&mut p, bad([0.5, 0.0, 0.0], 0.01), "outside [0.03, 0.5]");
        refused(&mut p, bad([0.5, 0.0, 0.0], 0.9), "outside");
        refused(&mut p, bad([f64::NAN, 0.0, 0.0], 0.1), "finite");
        refused(&mut p, bad([0.5, 0.0, 0.0], f64::INFINITY), "finite");
        refused(&mut p, bad([3.0, 0.0, 0.0], 0.1), "beyond the 1.5 m limit");
        assert_eq!(p.phase(), Phase::Idle);
    }

    #[test]
    fn exploration_progress_and_finish() {
        let mut p = at(Phase::Exploring);
        assert!(p.event(Event::ExplorationPlanned { total: 4 }));
        assert!(p.event(Event::ViewReached));
        assert!(p.event(Event::ViewReached));
        let s = p.snapshot();
        assert_eq!((s.views_done, s.views_total), (2, 4));
        assert!(p.event(Event::ExplorationFinished));
        assert_eq!(p.phase(), Phase::Segmented);
        assert!(p.detail().contains("2 segments"));
    }

    #[test]
    fn exploration_without_segments_fails() {
        let mut p = fresh();
        p.command(1, aoi()).unwrap();
        p.event(Event::ExplorationFinished);
        assert_eq!(p.phase(), Phase::Failed);
        assert!(p.detail().contains("no segments"));
    }

    #[test]
    fn exploration_failure() {
        let mut p = at(Phase::Exploring);
        assert!(p.event(Event::ExplorationFailed("no feasible view".into())));
        assert_eq!(p.phase(), Phase::Failed);
        assert_eq!(p.detail(), "exploration failed: no feasible view");
    }

    #[test]
    fn select_from_every_phase_with_a_map() {
        for phase in [
            Phase::Segmented,
            Phase::Selected,
            Phase::CandidatesReady,
            Phase::Done,
            Phase::Failed,
        ] {
            let mut p = at(phase);
            let e = p.command(7, Command::Select { segment_id: 3 }).unwrap();
            assert_eq!(p.phase(), Phase::Selected, "from {phase}");
            assert_eq!(p.selected(), Some(3));
            assert_eq!(p.snapshot().candidate_count, None);
            assert_eq!(
                e,
                vec![Effect::Publish {
                    kind: OperatorCommandKind::SelectSegment,
                    segment_id: 3,
                    aoi: None
                }]
            );
        }
    }

    #[test]
    fn select_refusals() {
        refused(
            &mut at(Phase::Idle),
            Command::Select { segment_id: 3 },
            "no map yet",
        );
        refused(
            &mut at(Phase::Exploring),
            Command::Select { segment_id: 3 },
            "wait until the exploration has finished",
        );
        refused(
            &mut at(Phase::Executing),
            Command::Select { segment_id: 3 },
            "abort first",
        );
        refused(
            &mut at(Phase::Segmented),
            Command::Select { segment_id: 4 },
            "segment 4 is not in the map (known: 3, 5)",
        );
        refused(
            &mut at(Phase::Segmented),
            Command::Select { segment_id: 0 },
            "unlabelled",
        );
        // Failed before any segment arrived.
        let mut p = fresh();
        p.command(1, aoi()).unwrap();
        p.event(Event::ExplorationFailed("x".into()));
        refused(
            &mut p,
            Command::Select { segment_id: 3 },
            "the map has no segments",
        );
    }

    #[test]
    fn candidates_arrive_only_for_the_selection() {
        let mut p = at(Phase::Selected);
        assert!(!p.event(Event::Candidates {
            segment_id: 3,
            count: 2
        }));
        assert_eq!(p.phase(), Phase::Selected);
        assert!(p.event(Event::Candidates {
            segment_id: 5,
            count: 2
        }));
        assert_eq!(p.phase(), Phase::CandidatesReady);
        assert_eq!(p.snapshot().candidate_count, Some(2));
        // A new answer for the same segment replaces the count.
        assert!(p.event(Event::Candidates {
            segment_id: 5,
            count: 0
        }));
        assert_eq!(p.snapshot().candidate_count, Some(0));
        // Candidates in other phases are stale.
        let mut p = at(Phase::Segmented);
        assert!(!p.event(Event::Candidates {
            segment_id: 5,
            count: 2
        }));
        assert_eq!(p.phase(), Phase::Segmented);
    }

    #[test]
    fn a_refused_plan_falls_back_to_the_next_candidate_within_the_attempts() {
        // `at(CandidatesReady)` has segment 5 selected with 2 candidates: give it 4.
        let mut p = at(Phase::CandidatesReady);
        p.event(Event::Candidates {
            segment_id: 5,
            count: 4,
        });
        p.command(8, Command::Execute { rank: 0 }).unwrap();
        assert_eq!(
            p.plan_refused("approach blocked", 3),
            Some(Effect::StartExecution {
                segment_id: 5,
                rank: 1
            })
        );
        assert_eq!(p.phase(), Phase::Executing);
        assert_eq!(p.snapshot().executing_rank, Some(1));
        assert!(
            p.detail()
                .contains("candidate 0 could not be planned: approach blocked")
        );
        assert_eq!(
            p.plan_refused("no IK", 3),
            Some(Effect::StartExecution {
                segment_id: 5,
                rank: 2
            })
        );
        // The third refusal uses up the attempts.
        assert_eq!(p.plan_refused("no path", 3), None);
        assert_eq!(p.phase(), Phase::Failed);
        assert!(
            p.detail().contains(
                "3 candidate(s) tried, none could be planned; last (candidate 2): no path"
            ),
            "{}",
            p.detail()
        );
        // Out of candidates before the attempts: rank 3 is the last of 4.
        let mut p = at(Phase::CandidatesReady);
        p.event(Event::Candidates {
            segment_id: 5,
            count: 4,
        });
        p.command(9, Command::Execute { rank: 3 }).unwrap();
        assert_eq!(p.plan_refused("x", 5), None);
        assert_eq!(p.phase(), Phase::Failed);
        // A new execution starts counting again.
        p.command(10, Command::Select { segment_id: 5 }).unwrap();
        p.event(Event::Candidates {
            segment_id: 5,
            count: 4,
        });
        p.command(11, Command::Execute { rank: 0 }).unwrap();
        assert!(p.plan_refused("x", 2).is_some());
        // Not executing: nothing to fall back from.
        let mut p = at(Phase::Segmented);
        assert_eq!(p.plan_refused("x", 5), None);
        assert_eq!(p.phase(), Phase::Segmented);
    }

    #[test]
    fn waiting_for_candidates_times_out_only_while_selected() {
        let mut p = at(Phase::Selected);
        assert!(p.event(Event::CandidatesTimedOut("no answer in 20 s".into())));
        assert_eq!(p.phase(), Phase::Failed);
        assert!(
            p.detail()
                .contains("no grasp candidates: no answer in 20 s")
        );
        let mut p = at(Phase::CandidatesReady);
        assert!(!p.event(Event::CandidatesTimedOut("late".into())));
        assert_eq!(p.phase(), Phase::CandidatesReady);
    }

    #[test]
    fn execute_and_finish() {
        let mut p = at(Phase::CandidatesReady);
        let e = p.command(8, Command::Execute { rank: 2 }).unwrap();
        assert_eq!(p.phase(), Phase::Executing);
        assert_eq!(
            e,
            vec![
                publish(OperatorCommandKind::Execute),
                Effect::StartExecution {
                    segment_id: 5,
                    rank: 2
                }
            ]
        );
        assert_eq!(p.snapshot().executing_rank, Some(2));
        assert!(p.event(Event::ExecutionFinished));
        assert_eq!(p.phase(), Phase::Done);
    }

    #[test]
    fn execution_failure() {
        let mut p = at(Phase::Executing);
        assert!(p.event(Event::ExecutionFailed("no path".into())));
        assert_eq!(p.phase(), Phase::Failed);
        assert_eq!(p.detail(), "execution failed: no path");
    }

    #[test]
    fn execute_refusals() {
        let ex = Command::Execute { rank: 0 };
        refused(&mut at(Phase::Idle), ex, "no segment is selected");
        refused(&mut at(Phase::Segmented), ex, "no segment is selected");
        refused(&mut at(Phase::Done), ex, "no segment is selected");
        refused(&mut at(Phase::Failed), ex, "no segment is selected");
        refused(&mut at(Phase::Exploring), ex, "abort first");
        refused(&mut at(Phase::Selected), ex, "not ready yet");
        refused(&mut at(Phase::Executing), ex, "already being executed");
        refused(
            &mut at(Phase::CandidatesReady),
            Command::Execute { rank: 3 },
            "no candidate of rank 3 (3 candidates)",
        );
        let mut p = at(Phase::Selected);
        p.event(Event::Candidates {
            segment_id: 5,
            count: 0,
        });
        refused(&mut p, ex, "no valid grasp for segment 5");
    }

    #[test]
    fn abort_is_never_refused() {
        for phase in Phase::ALL {
            let mut p = at(phase);
            let e = p.command(9, Command::Abort).unwrap();
            assert_eq!(
                e,
                vec![publish(OperatorCommandKind::Abort), Effect::StopMotion]
            );
            let expect = if phase.arm_moving() {
                Phase::Failed
            } else {
                phase
            };
            assert_eq!(p.phase(), expect, "abort from {phase}");
            if phase.arm_moving() {
                assert!(p.detail().contains("aborted by the operator"));
            }
        }
    }

    #[test]
    fn reset_from_resting_phases_and_refused_while_moving() {
        for phase in Phase::ALL {
            let mut p = at(phase);
            if phase.arm_moving() {
                refused(&mut p, Command::Reset, "abort first");
                continue;
            }
            let e = p.command(4, Command::Reset).unwrap();
            assert_eq!(e, vec![publish(OperatorCommandKind::Reset)]);
            let s = p.snapshot();
            assert_eq!(s.phase, Phase::Idle);
            assert_eq!(
                (s.aoi, s.selected_segment, s.segment_count),
                (None, None, 0)
            );
        }
    }

    #[test]
    fn stale_events_are_ignored() {
        for phase in Phase::ALL {
            let mut p = at(phase);
            let before = p.phase();
            if phase != Phase::Exploring {
                assert!(!p.event(Event::ExplorationFinished));
                assert!(!p.event(Event::ViewReached));
                assert!(!p.event(Event::ExplorationPlanned { total: 3 }));
                assert!(!p.event(Event::ExplorationFailed("x".into())));
            }
            if phase != Phase::Executing {
                assert!(!p.event(Event::ExecutionFinished));
                assert!(!p.event(Event::ExecutionFailed("x".into())));
            }
            assert_eq!(p.phase(), before);
        }
    }

    #[test]
    fn message_mirrors_the_state() {
        let p = at(Phase::CandidatesReady);
        let mut m = shared_types::ProcedureState::default();
        p.fill_message(&mut m, 0.25);
        assert_eq!(m.phase().unwrap(), Phase::CandidatesReady);
        assert_eq!(m.selected_segment, 5);
        assert_eq!(m.candidate_count, 3);
        assert_eq!(m.aoi_radius_m, 0.15);
        assert_eq!(m.last_command_id, 2);
        assert_eq!(m.unknown_fraction, 0.25);
        assert!(m.detail.as_str().contains("3 ranked grasps"));
    }
}
