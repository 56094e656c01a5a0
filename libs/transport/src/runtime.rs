//! The process runtime: node, ports by topic key, heartbeat, event loop, signals.

use std::cell::{Cell, RefCell};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::node::Node;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use shared_types::{HealthState, Message, Name, ProcessHealth, Text};

use crate::config::LoadedConfig;
use crate::ports::{Input, Publisher, Subscriber, TopicServices};
use crate::{ENV_PIPELINE_CONFIG, ENV_PROCESS_NAME, IoxService, TransportError};

/// What the handler of [`Runtime::run`] wants next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Keep running.
    Continue,
    /// Leave the loop; [`Runtime::run`] returns [`ExitReason::Stopped`].
    Stop,
}

/// Why [`Runtime::run`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExitReason {
    /// SIGTERM or SIGINT: the process should clean up and exit 0.
    Signal,
    /// The handler returned [`Flow::Stop`].
    Stopped,
}

/// Why the handler is called.
#[derive(Debug, Clone, Copy, Default)]
pub struct Wake {
    fired: u64,
    /// The periodic tick (the `period` of [`Runtime::run`]) is due.
    pub tick: bool,
}

impl Wake {
    /// Whether input `index` (position in the `inputs` of [`Runtime::run`]) has new data.
    pub fn input(&self, index: usize) -> bool {
        index < 64 && self.fired & (1 << index) != 0
    }

    /// Whether any input has new data.
    pub fn any_input(&self) -> bool {
        self.fired != 0
    }
}

static TERMINATION: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
static SIGNALS: std::sync::Once = std::sync::Once::new();

/// Installs the SIGTERM/SIGINT handling of the process (idempotent).
///
/// iceoryx2's own handler is installed first (it wakes a waiting WaitSet), then ours, which
/// chains to it and sets a flag that nothing resets. iceoryx2's flag is consumed by whichever
/// iceoryx2 call looks at it first, so the loop relies on ours.
pub fn install_signal_handling() {
    SIGNALS.call_once(|| {
        let _ = iceoryx2_bb_posix::signal::SignalHandler::termination_requested();
        for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
            // SAFETY: the action only stores to an atomic, which is async-signal-safe.
            let r = unsafe {
                signal_hook::low_level::register(sig, || TERMINATION.store(true, Ordering::SeqCst))
            };
            if let Err(e) = r {
                tracing::error!("cannot install the handler of signal {sig}: {e}");
            }
        }
    });
}

/// True once SIGTERM or SIGINT has arrived; long computations check it between steps.
pub fn shutdown_requested() -> bool {
    TERMINATION.load(Ordering::SeqCst)
}

/// One process's connection to the pipeline.
pub struct Runtime {
    name: String,
    config: LoadedConfig,
    node: Node<IoxService>,
    health: Publisher<ProcessHealth>,
    started: Instant,
    state: Cell<HealthState>,
    detail: RefCell<String>,
    loop_count: Cell<u64>,
    error_count: Cell<u64>,
    dropped: Arc<AtomicU64>,
    next_heartbeat: Cell<Instant>,
}

impl core::fmt::Debug for Runtime {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Runtime")
            .field("name", &self.name)
            .field("config", &self.config.path)
            .field("state", &self.state.get())
            .finish_non_exhaustive()
    }
}

impl Runtime {
    /// Joins the pipeline described by [`ENV_PIPELINE_CONFIG`] (default
    /// `config/pipeline.toml`) as the process named by [`ENV_PROCESS_NAME`] (default
    /// `default_name`), as the supervisor sets them.
    pub fn from_env(default_name: &str) -> Result<Self, TransportError> {
        let path = std::env::var_os(ENV_PIPELINE_CONFIG)
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from("config/pipeline.toml"));
        let name = std::env::var(ENV_PROCESS_NAME).unwrap_or_else(|_| default_name.to_string());
        Self::new(LoadedConfig::load(&path)?, &name)
    }

    /// Joins the pipeline `config` as the process `name`.
    pub fn new(config: LoadedConfig, name: &str) -> Result<Self, TransportError> {
        install_signal_handling();
        let node = crate::create_node(&config.config.pipeline, name)?;
        let health_topic = crate::config::health_topic_config();
        let health_service = config.config.health_service_name(name);
        let services = TopicServices::<ProcessHealth>::open(
            &node,
            &format!("health/{name}"),
            &health_service,
            &health_topic,
        )?;
        let health = Publisher::new(&services)?;
        let rt = Self {
            name: name.to_string(),
            config,
            node,
            health,
            started: Instant::now(),
            state: Cell::new(HealthState::Starting),
            detail: RefCell::new(String::new()),
            loop_count: Cell::new(0),
            error_count: Cell::new(0),
            dropped: Arc::new(AtomicU64::new(0)),
            next_heartbeat: Cell::new(Instant::now()),
        };
        rt.heartbeat()?;
        Ok(rt)
    }

    /// The process's name in the pipeline.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The pipeline config.
    pub fn config(&self) -> &LoadedConfig {
        &self.config
    }

    /// The iceoryx2 node (for request-response services and other patterns).
    pub fn node(&self) -> &Node<IoxService> {
        &self.node
    }

    fn services<T: Message>(&self, topic: &str) -> Result<TopicServices<T>, TransportError> {
        let cfg = &self.config.config;
        let tc = cfg
            .topic(topic)
            .ok_or_else(|| TransportError::UnknownTopic {
                topic: topic.into(),
                defined: cfg.topics.keys().cloned().collect::<Vec<_>>().join(", "),
            })?;
        let service = cfg.service_name(topic).expect("topic exists");
        TopicServices::open(&self.node, topic, &service, tc)
    }

    /// A publisher of topic `topic` (a key of `[topics]`).
    pub fn publisher<T: Message>(&self, topic: &str) -> Result<Publisher<T>, TransportError> {
        Publisher::new(&self.services::<T>(topic)?)
    }

    /// A subscriber of topic `topic` (a key of `[topics]`).
    pub fn subscriber<T: Message>(&self, topic: &str) -> Result<Subscriber<T>, TransportError> {
        Subscriber::new(&self.services::<T>(topic)?, self.dropped.clone())
    }

    /// Sets the state reported in the heartbeat, with a human-readable detail.
    pub fn set_state(&self, state: HealthState, detail: &str) {
        // Log transitions, and new details of a fault; a running process's detail (progress
        // counters) changes too often to log, and so does a fault's whose only change is in
        // its counters (digits are ignored in the comparison).
        let changed = state != self.state.get();
        let words = |d: &str| {
            d.chars()
                .filter(|c| !c.is_ascii_digit())
                .collect::<String>()
        };
        let new_fault = matches!(state, HealthState::Faulted | HealthState::Degraded)
            && words(&self.detail.borrow()) != words(detail);
        if changed || new_fault {
            match state {
                HealthState::Faulted | HealthState::Degraded => {
                    tracing::warn!(process = %self.name, ?state, detail, "health changed")
                }
                _ => tracing::info!(process = %self.name, ?state, detail, "health changed"),
            }
        }
        self.state.set(state);
        detail.clone_into(&mut self.detail.borrow_mut());
    }

    /// The state last set.
    pub fn state(&self) -> HealthState {
        self.state.get()
    }

    /// Counts an error the process handled and continued after.
    pub fn count_error(&self) {
        self.error_count.set(self.error_count.get() + 1);
    }

    /// Publishes the heartbeat now.
    pub fn heartbeat(&self) -> Result<(), TransportError> {
        let now = Instant::now();
        self.next_heartbeat
            .set(now + self.config.config.pipeline.heartbeat_period());
        let detail = self.detail.borrow();
        self.health.publish_with(|h| {
            h.header.stamp_ns = shared_types::now_ns();
            h.name = Name::truncating(&self.name);
            h.pid = std::process::id();
            h.state = self.state.get() as u32;
            h.uptime_ns = now.duration_since(self.started).as_nanos() as u64;
            h.loop_count = self.loop_count.get();
            h.error_count = self.error_count.get();
            h.dropped_samples = self.dropped.load(Ordering::Relaxed);
            h.detail = Text::truncating(&detail);
        })?;
        Ok(())
    }

    fn heartbeat_if_due(&self) -> Result<(), TransportError> {
        if Instant::now() >= self.next_heartbeat.get() {
            self.heartbeat()?;
        }
        Ok(())
    }

    /// The event loop.
    ///
    /// Sleeps until one of `inputs` has new data, the `period` tick is due, or a signal
    /// arrives; sends the heartbeat on time in between. `handler` is called with what woke
    /// the loop; it should read all pending samples of the inputs that fired. The state is
    /// set to `Running` on entry unless the process already reported otherwise.
    ///
    /// Returns [`ExitReason::Signal`] after SIGTERM/SIGINT (having reported `Stopping`), or
    /// [`ExitReason::Stopped`] when the handler says so. A handler error ends the loop and is
    /// returned: the process should exit non-zero and let the supervisor decide.
    pub fn run<E, F>(
        &self,
        inputs: &[&dyn Input],
        period: Option<Duration>,
        mut handler: F,
    ) -> Result<ExitReason, E>
    where
        E: From<TransportError>,
        F: FnMut(&Runtime, Wake) -> Result<Flow, E>,
    {
        let waitset_err = |what: &str, e: &dyn core::fmt::Debug| TransportError::WaitSet {
            message: format!("{what}: {e:?}"),
        };
        if inputs.len() > 64 {
            return Err(waitset_err("too many inputs", &inputs.len()).into());
        }
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<IoxService>()
            .map_err(|e| waitset_err("cannot create the WaitSet", &e))?;
        let guards = inputs
            .iter()
            .map(|i| {
                waitset
                    .attach_notification(i.listener())
                    .map_err(|e| waitset_err(&format!("cannot attach topic {}", i.topic()), &e))
            })
            .collect::<Result<Vec<_>, _>>()?;
        if self.state.get() == HealthState::Starting {
            self.set_state(HealthState::Running, "");
        }
        self.heartbeat()?;
        let mut next_tick = period.map(|p| Instant::now() + p);
        loop {
            self.heartbeat_if_due()?;
            let now = Instant::now();
            let mut wake_at = self.next_heartbeat.get();
            if let Some(t) = next_tick {
                wake_at = wake_at.min(t);
            }
            let timeout = wake_at.saturating_duration_since(now);
            let mut fired = 0u64;
            let result = if guards.is_empty() {
                // A WaitSet refuses to wait on nothing; sleep, but stay responsive to signals.
                std::thread::sleep(timeout.min(Duration::from_millis(50)));
                if shutdown_requested() {
                    WaitSetRunResult::TerminationRequest
                } else {
                    WaitSetRunResult::AllEventsHandled
                }
            } else {
                waitset
                    .wait_and_process_once_with_timeout(
                        |id| {
                            for (i, g) in guards.iter().enumerate() {
                                if id.has_event_from(g) {
                                    fired |= 1 << i;
                                }
                            }
                            CallbackProgression::Continue
                        },
                        timeout,
                    )
                    .map_err(|e| waitset_err("wait failed", &e))?
            };
            if shutdown_requested()
                || matches!(
                    result,
                    WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt
                )
            {
                self.set_state(HealthState::Stopping, "termination requested");
                self.heartbeat()?;
                return Ok(ExitReason::Signal);
            }
            for (i, input) in inputs.iter().enumerate() {
                if fired & (1 << i) != 0 {
                    input.drain_wakeups();
                }
            }
            let mut tick = false;
            if let (Some(t), Some(p)) = (next_tick, period)
                && Instant::now() >= t
            {
                tick = true;
                // No catch-up burst after an overrun: the next tick is one period from now
                // at the latest.
                let mut next = t + p;
                if next <= Instant::now() {
                    next = Instant::now() + p;
                }
                next_tick = Some(next);
            }
            if fired != 0 || tick {
                self.loop_count.set(self.loop_count.get() + 1);
                if handler(self, Wake { fired, tick })? == Flow::Stop {
                    return Ok(ExitReason::Stopped);
                }
            }
        }
    }
}
