//! The pipeline config file (`config/pipeline.toml`): processes, topics and their QoS.
//!
//! One file describes the whole pipeline. The supervisor reads it to start the processes;
//! every process reads it (path in [`ENV_PIPELINE_CONFIG`](crate::ENV_PIPELINE_CONFIG)) to
//! find its topics, so that topic names and QoS are defined exactly once.
//!
//! Every table rejects unknown keys; every error names the file, the key and what was
//! expected.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;

/// A config file that could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{}: cannot read the config file: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A key holds something other than expected (or is unknown, or missing).
    #[error("{}: {}{message}", path.display(), if key.is_empty() { String::new() } else { format!("key `{key}`: ") })]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Dotted key path, e.g. `process[2].restart.policy`; empty for the whole file.
        key: String,
        /// What was wrong and what was expected, with the line when known.
        message: String,
    },
}

/// The whole pipeline file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineConfig {
    /// Names and prefixes shared by every process.
    #[serde(default)]
    pub pipeline: PipelineSection,
    /// Supervisor timing.
    #[serde(default)]
    pub supervisor: SupervisorSection,
    /// Topics by key; processes refer to topics by key.
    #[serde(default)]
    pub topics: BTreeMap<String, TopicConfig>,
    /// The processes, in the file's order (the start order where `after` allows).
    #[serde(default, rename = "process")]
    pub processes: Vec<ProcessSpec>,
}

/// `[pipeline]`: identity of one running pipeline.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineSection {
    /// Human-readable name, used in logs and for the default control socket.
    pub name: String,
    /// Prefix of every iceoryx2 service name: topic `depth` is service `<prefix>/depth`.
    /// Two pipelines with different prefixes never see each other's data.
    pub service_prefix: String,
    /// Prefix of every iceoryx2 file in `/dev/shm` and `/tmp/iceoryx2` (iceoryx2's global
    /// `prefix`), so that a pipeline's shared-memory state can be listed and checked.
    pub iox_prefix: String,
    /// Period of every process's heartbeat (`health/<name>`), milliseconds.
    pub heartbeat_period_ms: u64,
    /// Unix socket where the supervisor answers `status` and `stop`; default
    /// `/tmp/rescue-grasp/<name>.sock`.
    pub control_socket: Option<PathBuf>,
}

impl Default for PipelineSection {
    fn default() -> Self {
        Self {
            name: "rescue-grasp".into(),
            service_prefix: "rg".into(),
            iox_prefix: "rg_".into(),
            heartbeat_period_ms: 100,
            control_socket: None,
        }
    }
}

impl PipelineSection {
    /// The control socket path, defaulted from the name.
    pub fn control_socket_path(&self) -> PathBuf {
        self.control_socket
            .clone()
            .unwrap_or_else(|| PathBuf::from(format!("/tmp/rescue-grasp/{}.sock", self.name)))
    }

    /// The heartbeat period.
    pub fn heartbeat_period(&self) -> Duration {
        Duration::from_millis(self.heartbeat_period_ms)
    }
}

/// `[supervisor]`: timing of the supervisor.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisorSection {
    /// How often deadlines and timers are checked, milliseconds (exits are noticed at once).
    pub tick_ms: u64,
    /// Time between SIGTERM and SIGKILL when stopping a process, milliseconds.
    pub shutdown_grace_ms: u64,
    /// Default time a process has from spawn to its first heartbeat, milliseconds.
    pub startup_timeout_ms: u64,
    /// Default heartbeat deadline, milliseconds: a process silent for longer is hung.
    pub heartbeat_deadline_ms: u64,
    /// Folder holding the process binaries; default: the supervisor executable's folder,
    /// then `PATH`.
    pub bin_dir: Option<PathBuf>,
    /// When the supervisor runs under `cargo run` and a binary is missing, build it with the
    /// same cargo and profile before starting (a fresh checkout then runs with one command).
    pub build_missing: bool,
}

impl Default for SupervisorSection {
    fn default() -> Self {
        Self {
            tick_ms: 10,
            shutdown_grace_ms: 3000,
            startup_timeout_ms: 10_000,
            heartbeat_deadline_ms: 1000,
            bin_dir: None,
            build_missing: true,
        }
    }
}

/// What happens to a sample when a subscriber's buffer is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Overflow {
    /// The oldest unread sample is replaced (a slow subscriber sees the latest data; the
    /// publisher never waits). The default: sensors must never be slowed down.
    OverwriteOldest,
    /// The publisher retries until the subscriber has room (lossless, can stall the publisher).
    Block,
    /// The new sample is not delivered to that subscriber.
    DiscardNewest,
}

/// `[topics.<key>]`: one topic and its QoS.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TopicConfig {
    /// Service name below the pipeline's prefix; default: the topic's key.
    #[serde(default)]
    pub service: Option<String>,
    /// The message type name, e.g. `rescue_grasp/DepthFrame/v1`; checked against the type a
    /// process opens the topic with.
    #[serde(rename = "type")]
    pub type_name: String,
    /// Samples a late subscriber receives on connect.
    #[serde(default)]
    pub history: usize,
    /// Samples a subscriber can hold unread.
    #[serde(default = "defaults::subscriber_buffer")]
    pub subscriber_buffer: usize,
    /// Samples a subscriber can hold borrowed at once.
    #[serde(default = "defaults::max_borrowed")]
    pub subscriber_max_borrowed: usize,
    /// Samples a publisher can hold loaned at once.
    #[serde(default = "defaults::max_loaned")]
    pub publisher_max_loaned: usize,
    /// Publishers the service admits (count one spare for a restarting process).
    #[serde(default = "defaults::max_publishers")]
    pub max_publishers: usize,
    /// Subscribers the service admits.
    #[serde(default = "defaults::max_subscribers")]
    pub max_subscribers: usize,
    /// Nodes that may open the service.
    #[serde(default = "defaults::max_nodes")]
    pub max_nodes: usize,
    /// Behaviour on a full subscriber buffer.
    #[serde(default = "defaults::overflow")]
    pub overflow: Overflow,
    /// Nominal publish rate, Hz (documentation and monitoring only).
    #[serde(default)]
    pub rate_hz: Option<f64>,
}

mod defaults {
    pub fn subscriber_buffer() -> usize {
        4
    }
    pub fn max_borrowed() -> usize {
        2
    }
    pub fn max_loaned() -> usize {
        2
    }
    pub fn max_publishers() -> usize {
        2
    }
    pub fn max_subscribers() -> usize {
        8
    }
    pub fn max_nodes() -> usize {
        16
    }
    pub fn overflow() -> super::Overflow {
        super::Overflow::OverwriteOldest
    }
    pub fn yes() -> bool {
        true
    }
}

impl TopicConfig {
    /// A topic of type `type_name` with default QoS (for tests and tools).
    pub fn with_type(type_name: &str) -> Self {
        Self {
            service: None,
            type_name: type_name.into(),
            history: 0,
            subscriber_buffer: defaults::subscriber_buffer(),
            subscriber_max_borrowed: defaults::max_borrowed(),
            publisher_max_loaned: defaults::max_loaned(),
            max_publishers: defaults::max_publishers(),
            max_subscribers: defaults::max_subscribers(),
            max_nodes: defaults::max_nodes(),
            overflow: defaults::overflow(),
            rate_hz: None,
        }
    }
}

/// QoS of the heartbeat topics `health/<name>` (fixed, not configurable: the supervisor and
/// every process must agree on it). The last heartbeat is kept for late subscribers.
pub fn health_topic_config() -> TopicConfig {
    TopicConfig {
        history: 1,
        subscriber_buffer: 4,
        max_publishers: 2,
        max_subscribers: 4,
        ..TopicConfig::with_type("rescue_grasp/ProcessHealth/v1")
    }
}

/// When a process is restarted after it exited.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Never: an exit, clean or not, leaves it stopped (or failed).
    Never,
    /// After a non-zero exit, a signal, or a hang; a clean exit 0 leaves it stopped.
    OnFailure,
    /// After every exit.
    Always,
}

/// `[process.restart]`: restart policy and back-off.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RestartSpec {
    /// When to restart.
    pub policy: RestartPolicy,
    /// Delay before the first restart after a healthy run, milliseconds; doubles with every
    /// further consecutive failure.
    pub initial_backoff_ms: u64,
    /// Upper bound of the back-off delay, milliseconds.
    pub max_backoff_ms: u64,
    /// Restarts allowed within `window_s`; one more and the process is marked failed.
    pub max_restarts: u32,
    /// Sliding window for `max_restarts`, seconds.
    pub window_s: u64,
    /// A process healthy (heartbeating) for this long has its back-off reset, milliseconds.
    pub stable_after_ms: u64,
}

impl Default for RestartSpec {
    fn default() -> Self {
        Self {
            policy: RestartPolicy::OnFailure,
            initial_backoff_ms: 10,
            max_backoff_ms: 5000,
            max_restarts: 5,
            window_s: 60,
            stable_after_ms: 5000,
        }
    }
}

/// `[[process]]`: one process of the pipeline.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessSpec {
    /// Unique name; also the heartbeat topic `health/<name>`.
    pub name: String,
    /// Executable: a bare name is looked up in the supervisor's `bin_dir` (default: next to
    /// the supervisor), then `PATH`; a path is used as it is (relative to the config file).
    pub binary: String,
    /// Cargo package that builds `binary` (for `build_missing`); default: `binary`.
    #[serde(default)]
    pub package: Option<String>,
    /// Command-line arguments.
    #[serde(default)]
    pub args: Vec<String>,
    /// Extra environment variables.
    #[serde(default)]
    pub env: BTreeMap<String, String>,
    /// Processes that must be running (first heartbeat seen) before this one starts.
    #[serde(default)]
    pub after: Vec<String>,
    /// Restart policy.
    #[serde(default)]
    pub restart: RestartSpec,
    /// Heartbeat deadline, milliseconds; default `[supervisor].heartbeat_deadline_ms`.
    #[serde(default)]
    pub heartbeat_deadline_ms: Option<u64>,
    /// Time from spawn to first heartbeat, milliseconds; default
    /// `[supervisor].startup_timeout_ms`.
    #[serde(default)]
    pub startup_timeout_ms: Option<u64>,
    /// When this process fails for good, the supervisor stops the whole pipeline safely.
    #[serde(default)]
    pub critical: bool,
    /// Whether the supervisor starts it at all.
    #[serde(default = "defaults::yes")]
    pub enabled: bool,
    /// Topic keys this process publishes.
    #[serde(default)]
    pub publishes: Vec<String>,
    /// Topic keys this process subscribes to.
    #[serde(default)]
    pub subscribes: Vec<String>,
}

impl ProcessSpec {
    /// The cargo package building the binary.
    pub fn package_name(&self) -> &str {
        self.package.as_deref().unwrap_or(&self.binary)
    }
}

/// A loaded, checked pipeline config and where it came from.
#[derive(Debug, Clone)]
pub struct LoadedConfig {
    /// Absolute path of the file.
    pub path: PathBuf,
    /// The content.
    pub config: PipelineConfig,
}

impl LoadedConfig {
    /// Reads and checks `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let abs = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
        let config = PipelineConfig::parse(&text, &abs)?;
        Ok(Self { path: abs, config })
    }

    /// The directory of the file (relative paths in it are relative to this).
    pub fn dir(&self) -> &Path {
        self.path.parent().unwrap_or(Path::new("."))
    }
}

/// Reads and parses a typed config file; errors name the file, the key and the line.
pub fn load_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse_toml(&text, path)
}

/// Where a process's own config file `file_name` (e.g. `arm_driver.toml`) is by default: next
/// to the pipeline file named by [`ENV_PIPELINE_CONFIG`](crate::ENV_PIPELINE_CONFIG) when it
/// exists there, else `config/<file_name>`.
pub fn default_process_config(file_name: &str) -> PathBuf {
    std::env::var_os(crate::ENV_PIPELINE_CONFIG)
        .map(PathBuf::from)
        .and_then(|p| p.parent().map(|d| d.join(file_name)))
        .filter(|p| p.exists())
        .unwrap_or_else(|| Path::new("config").join(file_name))
}

/// Deserializes `text` as TOML into `T`, naming `path`, the key and the line on error.
///
/// Shared by every typed config file of the project (the pipeline file and each process's
/// own config), so that all of them report errors the same way.
pub fn parse_toml<T: serde::de::DeserializeOwned>(
    text: &str,
    path: &Path,
) -> Result<T, ConfigError> {
    let invalid = |key: String, message: String| ConfigError::Invalid {
        path: path.to_path_buf(),
        key,
        message,
    };
    let de = toml::Deserializer::parse(text)
        .map_err(|e| invalid(String::new(), with_line(text, e.span(), e.message())))?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        let inner = e.into_inner();
        invalid(
            if key == "." { String::new() } else { key },
            with_line(text, inner.span(), inner.message()),
        )
    })
}

fn with_line(text: &str, span: Option<std::ops::Range<usize>>, message: &str) -> String {
    match span {
        Some(span) if span.start <= text.len() => {
            let line = text[..span.start].matches('\n').count() + 1;
            format!("{message} (line {line})")
        }
        _ => message.to_string(),
    }
}

impl PipelineConfig {
    /// Parses and checks the file content; `path` is used in error messages.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let config: PipelineConfig = parse_toml(text, path)?;
        config.check(path)?;
        Ok(config)
    }

    /// The topic with key `key`.
    pub fn topic(&self, key: &str) -> Option<&TopicConfig> {
        self.topics.get(key)
    }

    /// The full iceoryx2 service name of topic `key`.
    pub fn service_name(&self, key: &str) -> Option<String> {
        let topic = self.topics.get(key)?;
        Some(format!(
            "{}/{}",
            self.pipeline.service_prefix,
            topic.service.as_deref().unwrap_or(key)
        ))
    }

    /// The iceoryx2 service name of the heartbeat topic of process `name`.
    pub fn health_service_name(&self, name: &str) -> String {
        format!("{}/health/{}", self.pipeline.service_prefix, name)
    }

    /// The process named `name`.
    pub fn process(&self, name: &str) -> Option<&ProcessSpec> {
        self.processes.iter().find(|p| p.name == name)
    }

    /// Semantic checks the schema cannot express.
    fn check(&self, path: &Path) -> Result<(), ConfigError> {
        let err = |key: String, message: String| ConfigError::Invalid {
            path: path.to_path_buf(),
            key,
            message,
        };
        let p = &self.pipeline;
        if p.service_prefix.is_empty() || p.service_prefix.contains(char::is_whitespace) {
            return Err(err(
                "pipeline.service_prefix".into(),
                format!(
                    "expected a non-empty name without spaces, found {:?}",
                    p.service_prefix
                ),
            ));
        }
        if p.iox_prefix.is_empty()
            || !p
                .iox_prefix
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(err(
                "pipeline.iox_prefix".into(),
                format!(
                    "expected ASCII letters, digits, '_' or '-', found {:?}",
                    p.iox_prefix
                ),
            ));
        }
        if p.heartbeat_period_ms == 0 {
            return Err(err(
                "pipeline.heartbeat_period_ms".into(),
                "expected a period above 0 ms".into(),
            ));
        }
        if self.supervisor.tick_ms == 0 {
            return Err(err(
                "supervisor.tick_ms".into(),
                "expected a tick above 0 ms".into(),
            ));
        }
        for (key, t) in &self.topics {
            let k = |field: &str| format!("topics.{key}.{field}");
            if !t.type_name.starts_with("rescue_grasp/") {
                return Err(err(
                    k("type"),
                    format!(
                        "expected a message type name like \"rescue_grasp/DepthFrame/v1\", found {:?}",
                        t.type_name
                    ),
                ));
            }
            for (field, v) in [
                ("subscriber_buffer", t.subscriber_buffer),
                ("subscriber_max_borrowed", t.subscriber_max_borrowed),
                ("publisher_max_loaned", t.publisher_max_loaned),
                ("max_publishers", t.max_publishers),
                ("max_subscribers", t.max_subscribers),
                ("max_nodes", t.max_nodes),
            ] {
                if v == 0 {
                    return Err(err(k(field), "expected at least 1".into()));
                }
            }
            if t.history > t.subscriber_buffer {
                return Err(err(
                    k("history"),
                    format!(
                        "expected at most subscriber_buffer ({}), found {}",
                        t.subscriber_buffer, t.history
                    ),
                ));
            }
        }
        let mut names = BTreeSet::new();
        for (i, proc_) in self.processes.iter().enumerate() {
            let k = |field: &str| format!("process[{i}].{field}");
            if proc_.name.is_empty()
                || !proc_
                    .name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            {
                return Err(err(
                    k("name"),
                    format!(
                        "expected ASCII letters, digits, '_' or '-', found {:?}",
                        proc_.name
                    ),
                ));
            }
            if proc_.name.len() > shared_types::Name::CAPACITY {
                return Err(err(
                    k("name"),
                    format!(
                        "expected at most {} bytes, found {}",
                        shared_types::Name::CAPACITY,
                        proc_.name.len()
                    ),
                ));
            }
            if !names.insert(proc_.name.as_str()) {
                return Err(err(
                    k("name"),
                    format!("process name {:?} is used twice", proc_.name),
                ));
            }
            if proc_.binary.is_empty() {
                return Err(err(
                    k("binary"),
                    "expected an executable name or path".into(),
                ));
            }
            let r = &proc_.restart;
            if r.max_backoff_ms < r.initial_backoff_ms {
                return Err(err(
                    k("restart.max_backoff_ms"),
                    format!(
                        "expected at least initial_backoff_ms ({})",
                        r.initial_backoff_ms
                    ),
                ));
            }
            if r.window_s == 0 {
                return Err(err(
                    k("restart.window_s"),
                    "expected a window above 0 s".into(),
                ));
            }
            for (field, list) in [
                ("publishes", &proc_.publishes),
                ("subscribes", &proc_.subscribes),
            ] {
                for topic in list {
                    if !self.topics.contains_key(topic) {
                        return Err(err(
                            k(field),
                            format!(
                                "topic {topic:?} is not defined under [topics]; defined: {}",
                                self.topics.keys().cloned().collect::<Vec<_>>().join(", ")
                            ),
                        ));
                    }
                }
            }
        }
        for (i, proc_) in self.processes.iter().enumerate() {
            for dep in &proc_.after {
                if !names.contains(dep.as_str()) {
                    return Err(err(
                        format!("process[{i}].after"),
                        format!("expected the name of a process in this file, found {dep:?}"),
                    ));
                }
                if dep == &proc_.name {
                    return Err(err(
                        format!("process[{i}].after"),
                        "a process cannot wait for itself".into(),
                    ));
                }
            }
        }
        if let Some(cycle) = self.dependency_cycle() {
            return Err(err(
                "process.after".into(),
                format!(
                    "the start dependencies form a cycle: {}",
                    cycle.join(" -> ")
                ),
            ));
        }
        // Every subscribed topic needs a publisher among the enabled processes, unless the
        // topic is fed from outside the pipeline (replay), which the file marks by having no
        // enabled process subscribe... The check below catches typos and missing processes.
        for (i, proc_) in self.processes.iter().enumerate().filter(|(_, p)| p.enabled) {
            for topic in &proc_.subscribes {
                let published = self
                    .processes
                    .iter()
                    .any(|p| p.enabled && p.publishes.contains(topic));
                if !published {
                    return Err(err(
                        format!("process[{i}].subscribes"),
                        format!("topic {topic:?} has no enabled publisher in this pipeline"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// A cycle in the `after` graph, as a list of names, if there is one.
    fn dependency_cycle(&self) -> Option<Vec<String>> {
        // Iterative DFS with colours: 0 white, 1 on stack, 2 done.
        let index: BTreeMap<&str, usize> = self
            .processes
            .iter()
            .enumerate()
            .map(|(i, p)| (p.name.as_str(), i))
            .collect();
        let mut colour = vec![0u8; self.processes.len()];
        for start in 0..self.processes.len() {
            if colour[start] != 0 {
                continue;
            }
            let mut stack: Vec<(usize, usize)> = vec![(start, 0)];
            colour[start] = 1;
            while let Some(&mut (node, ref mut next)) = stack.last_mut() {
                let deps = &self.processes[node].after;
                if *next < deps.len() {
                    let dep = index[deps[*next].as_str()];
                    *next += 1;
                    match colour[dep] {
                        0 => {
                            colour[dep] = 1;
                            stack.push((dep, 0));
                        }
                        1 => {
                            let pos = stack.iter().position(|&(n, _)| n == dep).unwrap_or(0);
                            let mut cycle: Vec<String> = stack[pos..]
                                .iter()
                                .map(|&(n, _)| self.processes[n].name.clone())
                                .collect();
                            cycle.push(self.processes[dep].name.clone());
                            return Some(cycle);
                        }
                        _ => {}
                    }
                } else {
                    colour[node] = 2;
                    stack.pop();
                }
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<PipelineConfig, ConfigError> {
        PipelineConfig::parse(text, Path::new("test.toml"))
    }

    /// `check(input, expected error fragments)`: the error names the file, key and expectation.
    fn check_err(text: &str, key: &str, fragment: &str) {
        let e = parse(text).unwrap_err().to_string();
        assert!(e.starts_with("test.toml: "), "{e}");
        assert!(
            e.contains(&format!("key `{key}`")),
            "expected key {key} in: {e}"
        );
        assert!(e.contains(fragment), "expected {fragment:?} in: {e}");
    }

    const OK: &str = r#"
        [pipeline]
        name = "t"
        [topics.probe]
        type = "rescue_grasp/ProbeSample/v1"
        [[process]]
        name = "a"
        binary = "rg-probe"
        publishes = ["probe"]
        [[process]]
        name = "b"
        binary = "rg-probe"
        after = ["a"]
        subscribes = ["probe"]
        restart = { policy = "always", max_restarts = 3 }
    "#;

    #[test]
    fn parses_with_defaults() {
        let c = parse(OK).unwrap();
        assert_eq!(c.processes.len(), 2);
        assert_eq!(c.processes[1].restart.policy, RestartPolicy::Always);
        assert_eq!(c.processes[1].restart.initial_backoff_ms, 10);
        assert_eq!(c.topics["probe"].overflow, Overflow::OverwriteOldest);
        assert_eq!(c.service_name("probe").unwrap(), "rg/probe");
        assert_eq!(c.health_service_name("a"), "rg/health/a");
        assert_eq!(
            c.pipeline.control_socket_path(),
            PathBuf::from("/tmp/rescue-grasp/t.sock")
        );
    }

    #[test]
    fn unknown_key_names_key_and_line() {
        let text = OK.replace("max_restarts = 3", "max_restart = 3");
        check_err(
            &text,
            "process[1].restart.max_restart",
            "unknown field `max_restart`, expected one of",
        );
        let e = parse(&text).unwrap_err().to_string();
        assert!(e.contains("line 15"), "{e}");
    }

    #[test]
    fn wrong_enum_value_lists_expected() {
        let text = OK.replace("\"always\"", "\"sometimes\"");
        check_err(
            &text,
            "process[1].restart.policy",
            "expected one of `never`, `on-failure`, `always`",
        );
    }

    #[test]
    fn wrong_type_is_reported() {
        check_err(
            &OK.replace("name = \"t\"", "name = 5"),
            "pipeline.name",
            "expected a string",
        );
    }

    #[test]
    fn semantic_errors() {
        check_err(
            &OK.replace("after = [\"a\"]", "after = [\"zz\"]"),
            "process[1].after",
            "\"zz\"",
        );
        check_err(
            &OK.replace("publishes = [\"probe\"]", "publishes = [\"nope\"]"),
            "process[0].publishes",
            "not defined",
        );
        check_err(
            &OK.replace("publishes = [\"probe\"]", ""),
            "process[1].subscribes",
            "no enabled publisher",
        );
        check_err(
            &OK.replace("name = \"b\"", "name = \"a\""),
            "process[1].name",
            "used twice",
        );
        check_err(
            &OK.replace("type = \"rescue_grasp/ProbeSample/v1\"", "type = \"Probe\""),
            "topics.probe.type",
            "expected a message type name",
        );
        let cyc = OK.replace(
            "binary = \"rg-probe\"\n        publishes",
            "binary = \"rg-probe\"\n        after = [\"b\"]\n        publishes",
        );
        check_err(&cyc, "process.after", "cycle");
    }

    #[test]
    fn syntax_error_has_line() {
        let e = parse("[pipeline\nname = 1").unwrap_err().to_string();
        assert!(e.starts_with("test.toml: "), "{e}");
        assert!(e.contains("line 1"), "{e}");
    }
}
