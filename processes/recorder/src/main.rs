//! `recorder`: records every topic of the pipeline to MCAP; replays, summarises and repairs
//! recordings.

use std::any::Any;
use std::io::Write;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use recorder::config::RecorderConfig;
use recorder::writer::{RawChannel, Recording};
use shared_types::layout::Describe;
use shared_types::{HealthState, Message, MessageVisitor, ProcessHealth, visit_message_type};
use transport::{Flow, Input, Publisher, Runtime, Subscriber, TransportError};

/// Records all pipeline traffic to MCAP (raw layouts plus Foxglove schemas), and replays,
/// summarises or repairs recordings.
///
/// Without a subcommand it runs as the pipeline's recorder process (as the supervisor starts
/// it): every topic of the pipeline file, and every process's heartbeat, into
/// `<recordings>/<prefix>_<UTC start>_<NNN>.mcap`.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// Recorder config [default: config/recorder.toml if it exists, else built-in defaults].
    #[arg(long, global = true)]
    config: Option<PathBuf>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Record the pipeline (the default).
    Run {
        /// Folder for the files [default: $RG_RECORDINGS_DIR, else recordings/].
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Republish a recording's channels onto the pipeline with their original timing.
    Replay {
        /// The recording.
        file: PathBuf,
        /// Playback speed factor.
        #[arg(long, default_value_t = 1.0, conflicts_with = "fast")]
        speed: f64,
        /// As fast as possible (no timing).
        #[arg(long)]
        fast: bool,
        /// Topic keys to replay [default: all recorded topics except heartbeats].
        #[arg(long, num_args = 1..)]
        topics: Vec<String>,
        /// Start again at the end, until interrupted.
        #[arg(long = "loop")]
        repeat: bool,
    },
    /// Topics, schemas, message counts, time range and drops of an MCAP file.
    Info {
        /// The file.
        file: PathBuf,
        /// One JSON object (with at least `message_count` and `per_topic_counts`).
        #[arg(long)]
        json: bool,
    },
    /// Rewrite an unfinished or damaged file (killed recorder, power loss) as a valid,
    /// indexed file holding every complete chunk.
    Repair {
        /// The damaged file.
        file: PathBuf,
        /// Output [default: <file stem>.repaired.mcap next to it].
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
}

fn main() -> ExitCode {
    transport::init_logging();
    match try_main() {
        Ok(code) => code,
        // `recorder info ... | head`: a closed pipe is not an error.
        Err(e)
            if e.downcast_ref::<std::io::Error>()
                .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe) =>
        {
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("recorder: error: {e:#}");
            ExitCode::from(1)
        }
    }
}

fn try_main() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    let config = load_config(cli.config.as_deref())?;
    match cli.command.unwrap_or(Command::Run { out: None }) {
        Command::Run { out } => record(config, out),
        Command::Replay {
            file,
            speed,
            fast,
            topics,
            repeat,
        } => {
            anyhow::ensure!(
                speed > 0.0 && speed.is_finite(),
                "--speed must be positive, got {speed}"
            );
            replay(
                &file,
                if fast { None } else { Some(speed) },
                &topics,
                repeat,
            )
        }
        Command::Info { file, json } => {
            let info = recorder::info::info(&file)?;
            for w in &info.warnings {
                eprintln!("recorder: warning: {w}");
            }
            let mut out = std::io::stdout().lock();
            if json {
                writeln!(out, "{}", serde_json::to_string(&info)?)?;
            } else {
                print_info(&mut out, &info)?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Repair { file, out, json } => {
            let out = out.unwrap_or_else(|| {
                let stem = file
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default();
                file.with_file_name(format!("{stem}.repaired.mcap"))
            });
            let report = recorder::repair::repair(&file, &out, config.compression.to_mcap())?;
            if json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                println!(
                    "{} -> {}: {} messages on {} channels recovered; {} bytes kept, {} bytes of incomplete tail dropped{}",
                    report.input.display(),
                    report.output.display(),
                    report.messages,
                    report.channels,
                    report.valid_bytes,
                    report.discarded_bytes,
                    report
                        .stopped_because
                        .as_deref()
                        .map(|r| format!(" ({r})"))
                        .unwrap_or_default()
                );
                for d in &report.damaged_chunks {
                    println!("  skipped a damaged chunk: {d}");
                }
                if report.messages_without_channel > 0 {
                    println!(
                        "  {} messages dropped: their channel declaration was lost",
                        report.messages_without_channel
                    );
                }
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn load_config(path: Option<&Path>) -> anyhow::Result<RecorderConfig> {
    let (path, explicit) = match path {
        Some(p) => (p.to_path_buf(), true),
        None => (PathBuf::from("config/recorder.toml"), false),
    };
    match std::fs::read_to_string(&path) {
        Ok(text) => Ok(transport::config::parse_toml(&text, &path)?),
        Err(e) if !explicit && e.kind() == std::io::ErrorKind::NotFound => {
            Ok(RecorderConfig::default())
        }
        Err(e) => Err(e).with_context(|| format!("reading {}", path.display())),
    }
}

/// A subscribed topic whose samples go into the recording.
trait RecordedTopic {
    fn input(&self) -> &dyn Input;
    /// Writes every pending sample; returns how many were received.
    fn drain(
        &self,
        index: usize,
        rec: &mut Recording,
        foxglove: Option<&mut recorder::foxglove_out::Deriver>,
    ) -> Result<u64, TransportError>;
    fn dropped(&self) -> u64;
}

struct Typed<T: Message>(Subscriber<T>);

impl<T: Message> RecordedTopic for Typed<T> {
    fn input(&self) -> &dyn Input {
        &self.0
    }

    fn drain(
        &self,
        index: usize,
        rec: &mut Recording,
        foxglove: Option<&mut recorder::foxglove_out::Deriver>,
    ) -> Result<u64, TransportError> {
        let mut n = 0;
        let mut foxglove = foxglove;
        while let Some(sample) = self.0.receive()? {
            let log_time = shared_types::now_ns();
            let msg: &T = sample.payload();
            let fox = foxglove
                .as_deref_mut()
                .map(|d| d.derive(index, log_time, msg as &dyn Any))
                .unwrap_or_default();
            let h = msg.header();
            // A write error stops the recording (reported in the health); keep draining so
            // that publishers are never held up.
            let _ = rec.write(
                index,
                log_time,
                h.stamp_ns,
                h.sequence,
                msg.wire_bytes(),
                &fox,
            );
            n += 1;
        }
        Ok(n)
    }

    fn dropped(&self) -> u64 {
        self.0.dropped()
    }
}

struct OpenTopic<'a> {
    rt: &'a Runtime,
    key: &'a str,
}

impl MessageVisitor for OpenTopic<'_> {
    type Output = Result<(Box<dyn RecordedTopic>, String), TransportError>;
    fn visit<T: Message + Describe>(self) -> Self::Output {
        let sub = self.rt.subscriber::<T>(self.key)?;
        Ok((
            Box::new(Typed(sub)),
            shared_types::layout::layout_json::<T>(),
        ))
    }
}

fn record(config: RecorderConfig, out: Option<PathBuf>) -> anyhow::Result<ExitCode> {
    let rt = Runtime::from_env("recorder").context("joining the pipeline")?;
    let pipeline = rt.config().config.clone();
    let out = out
        .or_else(|| std::env::var_os(transport::ENV_RECORDINGS_DIR).map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("recordings"));
    let mut topics: Vec<(RawChannel, Box<dyn RecordedTopic>)> = Vec::new();
    for (key, topic) in &pipeline.topics {
        if (!config.topics.is_empty() && !config.topics.contains(key))
            || config.exclude.contains(key)
        {
            continue;
        }
        let (sub, layout_json) = visit_message_type(&topic.type_name, OpenTopic { rt: &rt, key })
            .with_context(|| {
                format!(
                    "topic `{key}`: type {} is not a known message type",
                    topic.type_name
                )
            })?
            .with_context(|| format!("subscribing to topic `{key}`"))?;
        let channel = RawChannel {
            topic: format!("/{key}"),
            key: key.clone(),
            type_name: topic.type_name.clone(),
            layout_json,
        };
        topics.push((channel, sub));
    }
    if config.health {
        let health_cfg = transport::config::health_topic_config();
        for p in pipeline.processes.iter().filter(|p| p.enabled) {
            let key = format!("health/{}", p.name);
            let sub = transport::open_subscriber::<ProcessHealth>(
                rt.node(),
                &key,
                &pipeline.health_service_name(&p.name),
                &health_cfg,
            )
            .with_context(|| format!("subscribing to {key}"))?;
            let channel = RawChannel {
                topic: format!("/{key}"),
                key,
                type_name: ProcessHealth::TYPE_NAME.into(),
                layout_json: shared_types::layout::layout_json::<ProcessHealth>(),
            };
            topics.push((channel, Box::new(Typed(sub))));
        }
    }
    anyhow::ensure!(
        !topics.is_empty(),
        "nothing to record: no topic of the pipeline file passes the recorder's topics/exclude lists"
    );
    let prefix = config
        .file_prefix
        .clone()
        .unwrap_or_else(|| pipeline.pipeline.name.clone());
    let (channels, subs): (Vec<_>, Vec<_>) = topics.into_iter().unzip();
    let tick = Duration::from_millis(config.chunk_max_age_ms.clamp(10, 1000) / 2);
    anyhow::ensure!(
        config.map_cloud_hz >= 0.0,
        "map_cloud_hz must be 0 (off) or positive, got {}",
        config.map_cloud_hz
    );
    let mut deriver = if config.foxglove {
        let robot = match &config.robot {
            Some(path) => Some(
                robot_model::load_robot_config(path, &[])
                    .with_context(|| {
                        format!("loading the robot model {} for link poses", path.display())
                    })?
                    .0,
            ),
            None => None,
        };
        Some(
            recorder::foxglove_out::Deriver::new(robot, nalgebra::Isometry3::identity())
                .with_map_cloud_hz(config.map_cloud_hz),
        )
    } else {
        None
    };
    let mut rec = Recording::create(&out, &prefix, &pipeline.pipeline.name, config, channels)
        .with_context(|| format!("starting a recording in {}", out.display()))?;
    tracing::info!(topics = subs.len(), dir = %out.display(), "recording");
    let inputs: Vec<&dyn Input> = subs.iter().map(|s| s.input()).collect();
    let mut seen_drops = vec![0u64; subs.len()];
    let mut received = 0u64;
    let mut files_opened = rec.files().len();
    let result = rt.run(&inputs, Some(tick), |rt, _wake| {
        for (i, s) in subs.iter().enumerate() {
            received += s.drain(i, &mut rec, deriver.as_mut())?;
            let d = s.dropped();
            if d > seen_drops[i] {
                rec.add_dropped(i, d - seen_drops[i]);
                seen_drops[i] = d;
            }
        }
        let _ = rec.tick();
        if let Some(d) = deriver.as_mut() {
            // A map cloud the throttle held back; or, in a file just opened (rotation, resumed
            // after a full disk), the current map, segments and grasps, so that every file
            // shows them from its start.
            let now = shared_types::now_ns();
            let fox = if rec.files().len() != files_opened {
                files_opened = rec.files().len();
                d.current_state(now)
            } else {
                d.tick(now)
            };
            let _ = rec.write_derived(now, &fox);
        }
        match rec.stopped() {
            Some(why) => rt.set_state(HealthState::Faulted, why),
            None => {
                let file = rec
                    .current_file()
                    .and_then(|p| p.file_name())
                    .map(|n| n.to_string_lossy().into_owned());
                rt.set_state(
                    HealthState::Running,
                    &format!("{received} messages, {}", file.unwrap_or_default()),
                );
            }
        }
        Ok::<_, anyhow::Error>(Flow::Continue)
    });
    if let Some(d) = deriver.as_mut() {
        // The map as it ends, when the throttle held back its last change.
        let now = shared_types::now_ns();
        let _ = rec.write_derived(now, &d.finish(now));
    }
    let files = rec.finish().context("finishing the recording")?;
    for f in &files {
        tracing::info!(file = %f.display(), "recording closed");
    }
    result?;
    Ok(ExitCode::SUCCESS)
}

/// A topic being replayed.
trait ReplayTopic {
    fn publish(&self, wire: &[u8]) -> Result<(), TransportError>;
}

impl<T: Message> ReplayTopic for Publisher<T> {
    fn publish(&self, wire: &[u8]) -> Result<(), TransportError> {
        let mut loan = self.loan()?;
        loan.fill_from_wire(wire)?;
        loan.send_as_recorded()?;
        Ok(())
    }
}

struct OpenPublisher<'a> {
    rt: &'a Runtime,
    key: &'a str,
}

impl MessageVisitor for OpenPublisher<'_> {
    type Output = Result<Box<dyn ReplayTopic>, TransportError>;
    fn visit<T: Message + Describe>(self) -> Self::Output {
        Ok(Box::new(self.rt.publisher::<T>(self.key)?))
    }
}

fn replay(
    file: &Path,
    speed: Option<f64>,
    only: &[String],
    repeat: bool,
) -> anyhow::Result<ExitCode> {
    let f = std::fs::File::open(file).with_context(|| format!("opening {}", file.display()))?;
    // SAFETY: read-only mapping.
    let map =
        unsafe { memmap2::Mmap::map(&f) }.with_context(|| format!("mapping {}", file.display()))?;
    let (all, refused) = recorder::replay::channels(&map, file)?;
    if all.is_empty() {
        bail!(
            "{}: nothing to replay: {}",
            file.display(),
            if refused.is_empty() {
                "the file has no channels".to_string()
            } else {
                refused.join("; ")
            }
        );
    }
    for r in &refused {
        tracing::warn!("not replayed: {r}");
    }
    let channels: Vec<_> = all
        .into_iter()
        .filter(|c| {
            if only.is_empty() {
                !c.key.starts_with("health/")
            } else {
                only.contains(&c.key)
            }
        })
        .collect();
    for k in only {
        anyhow::ensure!(
            channels.iter().any(|c| &c.key == k),
            "{}: no recorded topic `{k}`",
            file.display()
        );
    }
    let rt = Runtime::from_env("replay").context("joining the pipeline")?;
    let mut pubs = Vec::new();
    for c in &channels {
        let configured = rt
            .config()
            .config
            .topic(&c.key)
            .map(|t| t.type_name.clone());
        anyhow::ensure!(
            configured.as_deref() == Some(c.type_name.as_str()),
            "recorded topic `{}` ({}) is {} in the pipeline file {}",
            c.key,
            c.type_name,
            configured
                .map(|t| format!("of type {t}"))
                .unwrap_or_else(|| "not defined".into()),
            rt.config().path.display()
        );
        let p = visit_message_type(
            &c.type_name,
            OpenPublisher {
                rt: &rt,
                key: &c.key,
            },
        )
        .with_context(|| format!("{}: unknown message type {}", c.topic, c.type_name))??;
        pubs.push(p);
    }
    rt.set_state(
        HealthState::Running,
        &format!("replaying {}", file.display()),
    );
    let period = rt.config().config.pipeline.heartbeat_period();
    let mut counts = vec![0u64; channels.len()];
    let mut last_heartbeat = Instant::now();
    loop {
        let start = Instant::now();
        let mut first_log: Option<u64> = None;
        let mut failure: Option<anyhow::Error> = None;
        let damaged = recorder::replay::for_each_message(&map, &channels, |m| {
            if transport::shutdown_requested() {
                return ControlFlow::Break(());
            }
            if let Some(speed) = speed {
                let t0 = *first_log.get_or_insert(m.log_time_ns);
                let due = start
                    + Duration::from_secs_f64(
                        m.log_time_ns.saturating_sub(t0) as f64 / 1e9 / speed,
                    );
                while Instant::now() < due {
                    std::thread::sleep((due - Instant::now()).min(period));
                    if last_heartbeat.elapsed() >= period {
                        let _ = rt.heartbeat();
                        last_heartbeat = Instant::now();
                    }
                    if transport::shutdown_requested() {
                        return ControlFlow::Break(());
                    }
                }
            }
            if let Err(e) = pubs[m.channel].publish(m.data) {
                failure = Some(
                    anyhow::Error::new(e)
                        .context(format!("replaying {}", channels[m.channel].topic)),
                );
                return ControlFlow::Break(());
            }
            counts[m.channel] += 1;
            if last_heartbeat.elapsed() >= period {
                let _ = rt.heartbeat();
                last_heartbeat = Instant::now();
            }
            ControlFlow::Continue(())
        });
        if let Some(e) = failure {
            return Err(e);
        }
        for d in &damaged {
            tracing::warn!("{}: damaged, not replayed: {d}", file.display());
        }
        if !repeat || transport::shutdown_requested() {
            break;
        }
    }
    for (c, n) in channels.iter().zip(&counts) {
        println!("{:<32} {n:>8} messages", c.topic);
    }
    Ok(ExitCode::SUCCESS)
}

fn print_info(out: &mut impl Write, info: &recorder::info::FileInfo) -> std::io::Result<()> {
    writeln!(
        out,
        "file        {} ({} bytes)",
        info.path.display(),
        info.bytes
    )?;
    writeln!(
        out,
        "profile     {}   library: {}",
        info.profile, info.library
    )?;
    writeln!(out, "messages    {}", info.message_count)?;
    if let Some([a, b]) = info.log_time_ns {
        writeln!(
            out,
            "log time    {a} .. {b} ns ({:.3} s)",
            (b - a) as f64 / 1e9
        )?;
    }
    let codecs: Vec<&str> = info
        .compressions
        .iter()
        .map(|c| if c.is_empty() { "none" } else { c.as_str() })
        .collect();
    writeln!(
        out,
        "chunks      {} ({})",
        info.chunk_count,
        codecs.join(", ")
    )?;
    writeln!(
        out,
        "summary     {}",
        if info.summary_present {
            "present"
        } else {
            "missing"
        }
    )?;
    writeln!(
        out,
        "{:<40} {:>9} {:>8}  SCHEMA (ENCODING) / MESSAGE ENCODING",
        "TOPIC", "MESSAGES", "DROPPED"
    )?;
    for t in &info.topics {
        let dropped = info
            .drops
            .get(&t.topic)
            .map(|d| d.to_string())
            .unwrap_or_else(|| "-".into());
        writeln!(
            out,
            "{:<40} {:>9} {:>8}  {} ({}) / {}",
            t.topic, t.message_count, dropped, t.schema_name, t.schema_encoding, t.message_encoding
        )?;
    }
    Ok(())
}
