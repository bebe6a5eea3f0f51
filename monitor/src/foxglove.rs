//! `monitor --foxglove ADDR:PORT`: the live view for Foxglove, Lichtblick and PlotJuggler, a
//! Foxglove WebSocket server with the record's channels (`/servo/{axis}/state`, `…/command`,
//! the same protobuf schemas as `record.mcap`, so a layout made for the file works live) and,
//! once a second, `…/latency`, `…/counters` and `…/estimates` (JSON, from the report as it
//! stands).
//!
//! Off the loop's path: the monitor's drain decimates (every k-th sample by `seq`, the same
//! samples in every run) and copies what is kept into a bounded channel allocated at start-up
//! ([`LIVE_SLOTS`]) without ever waiting; a full channel drops the sample, counted per topic.
//! The server's own thread encodes and hands messages to the `foxglove` crate's server, whose
//! tokio runtime talks to the clients: a slow or vanished client costs that crate's per-client
//! queue, never the drain. A client that subscribes mid-run is sent the latest message of the
//! topic at once (then the stream).

use std::net::SocketAddr;
#[cfg(feature = "foxglove")]
use std::time::Duration;

#[cfg(not(feature = "foxglove"))]
pub use absent::FoxgloveFeed;
#[cfg(feature = "foxglove")]
pub use server::FoxgloveFeed;

/// Samples the channel to the server thread holds: 2 s of two 1 kHz topics.
pub const LIVE_SLOTS: usize = 4_096;
/// The default rate limit per topic: a plot cannot show more, and a browser keeps up.
pub const DEFAULT_MAX_RATE_HZ: f64 = 1_000.0;
/// How often the server thread takes what is waiting.
#[cfg(feature = "foxglove")]
const WAKE_INTERVAL: Duration = Duration::from_millis(2);
/// How many messages the crate keeps per client before it drops for that client.
#[cfg(feature = "foxglove")]
const CLIENT_BACKLOG: usize = 4_096;

/// `--foxglove` and `--foxglove-every`, shared by `monitor` and `servo-loop run`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct FoxgloveArgs {
    /// Serve the live view for Foxglove, Lichtblick and PlotJuggler (Foxglove WebSocket
    /// protocol) on ADDR:PORT, or on 127.0.0.1:PORT for a bare PORT (loopback unless told
    /// otherwise; 0.0.0.0:PORT serves other machines). Open `ws://ADDR:PORT` in the viewer.
    #[arg(long, value_name = "ADDR:PORT", value_parser = parse_addr)]
    pub foxglove: Option<SocketAddr>,
    /// Send every N-th state and command (by seq) to the live view; default: as few as keep each
    /// topic at most 1 kHz (every 10th of a 10 kHz loop). 1 is the full rate.
    #[arg(long, value_name = "N", requires = "foxglove", value_parser = clap::value_parser!(u64).range(1..))]
    pub foxglove_every: Option<u64>,
}

impl FoxgloveArgs {
    /// The options, if `--foxglove` was given.
    pub fn options(&self) -> Option<FoxgloveOptions> {
        self.foxglove.map(|addr| FoxgloveOptions { addr, every: self.foxglove_every })
    }

    /// The same flags for a child process's command line.
    pub fn to_args(&self) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(addr) = self.foxglove {
            out.extend(["--foxglove".to_owned(), addr.to_string()]);
        }
        if let Some(n) = self.foxglove_every {
            out.extend(["--foxglove-every".to_owned(), n.to_string()]);
        }
        out
    }
}

fn parse_addr(s: &str) -> Result<SocketAddr, String> {
    if let Ok(port) = s.parse::<u16>() {
        return Ok(SocketAddr::from(([127, 0, 0, 1], port)));
    }
    s.parse().map_err(|e| format!("{s:?}: must be ADDR:PORT (e.g. 127.0.0.1:8765) or a bare PORT: {e}"))
}

/// What `--foxglove` asks for.
#[derive(Debug, Clone, Copy)]
pub struct FoxgloveOptions {
    /// Where to listen (loopback unless told otherwise).
    pub addr: SocketAddr,
    /// Send every k-th state and command (by `seq`); `None`: the smallest k that keeps each
    /// topic at most [`DEFAULT_MAX_RATE_HZ`]. 1 is the full rate.
    pub every: Option<u64>,
}

impl FoxgloveOptions {
    /// The decimation for a loop of period `dt_s`.
    pub fn every_for(&self, dt_s: f64) -> u64 {
        self.every.unwrap_or_else(|| ((1.0 / dt_s) / DEFAULT_MAX_RATE_HZ).ceil().max(1.0) as u64).max(1)
    }
}

/// `report.json`'s `foxglove`: what the live server sent and dropped, per topic.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FoxgloveCounts {
    /// Where it listened.
    pub addr: String,
    /// Every k-th state and command (by `seq`) was offered.
    pub every: u64,
    /// Per topic: messages handed to the server (to every subscribed client).
    pub sent: std::collections::BTreeMap<String, u64>,
    /// Per topic: decimated samples dropped because the server thread was behind.
    pub dropped: std::collections::BTreeMap<String, u64>,
    /// Clients that subscribed to a topic during the run.
    pub subscriptions: u64,
}

/// Why the server cannot start.
#[derive(Debug, thiserror::Error)]
pub enum FoxgloveStartError {
    /// The crate refused (the address in use, above all).
    #[cfg(feature = "foxglove")]
    #[error("--foxglove {addr}: cannot start the server: {source}")]
    Server {
        /// The address.
        addr: SocketAddr,
        /// The crate's word.
        source: foxglove::FoxgloveError,
    },
    /// The server thread could not start.
    #[error("--foxglove: cannot start its thread: {0}")]
    Thread(#[source] std::io::Error),
    /// This monitor was built without the `foxglove` feature.
    #[error("--foxglove: this monitor was built without the live server (cargo feature `foxglove`, on by default): rebuild with default features")]
    NotBuilt,
}

/// The server, with the `foxglove` crate.
#[cfg(feature = "foxglove")]
mod server {
    use super::{
        FoxgloveCounts, FoxgloveOptions, FoxgloveStartError, CLIENT_BACKLOG, LIVE_SLOTS, WAKE_INTERVAL,
    };
    use crate::record::proto::{
        command_words, encode, file_descriptor_set, state_words, RecordedCommand, RecordedState,
        COMMAND_FIELDS, PACKAGE, STATE_FIELDS,
    };
    use crate::record::{topic, Topic};
    use crate::Report;
    use foxglove::websocket::{
        AnyClient, ChannelView, Client, GetParametersResponder, Parameter, ParameterHandler, ParameterType,
        ParameterValue, ServerListener, SetParametersResponder,
    };
    use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
    use std::collections::HashMap;
    use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TryRecvError, TrySendError};
    use std::sync::{Arc, Mutex};
    use std::thread::JoinHandle;

    enum Item {
        State(RecordedState),
        Command(RecordedCommand),
        Report(Box<Report>),
    }

    /// The monitor's side of the live server: the slot it offers samples through, the thread.
    #[derive(Debug)]
    pub struct FoxgloveFeed {
        tx: Option<SyncSender<Item>>,
        thread: Option<JoinHandle<FoxgloveCounts>>,
        every: u64,
        dropped_states: u64,
        dropped_commands: u64,
        dropped_reports: u64,
    }

    /// The channels the server serves.
    struct Channels {
        /// Holds the server's sink: dropped, the clients would be let go.
        _ctx: Arc<Context>,
        state: Arc<RawChannel>,
        command: Arc<RawChannel>,
        latency: Arc<RawChannel>,
        counters: Arc<RawChannel>,
        estimates: Arc<RawChannel>,
    }

    /// Subscriptions since the server thread last looked: (channel id, client's sink), to be sent
    /// the topic's latest message. Shared with the crate's runtime only, never the drain.
    #[derive(Default)]
    struct Pending(Mutex<Vec<(foxglove::ChannelId, Option<foxglove::SinkId>)>>);

    impl ServerListener for Pending {
        fn on_subscribe(&self, client: Client, channel: ChannelView) {
            if let Ok(mut p) = self.0.lock() {
                p.push((channel.id(), client.sink_id()));
            }
        }
    }

    /// The scenario as read-only parameters (`run.dt_s`, `plant.j`, …): a get answers them, a set
    /// changes nothing and answers the values as they are (the run's scenario is fixed).
    struct ScenarioParameters(Vec<Parameter>);

    impl ScenarioParameters {
        /// Every key of the scenario's TOML, `section.key`, with its value.
        fn of(scenario_toml: &str) -> Self {
            fn value(v: &toml::Value) -> Option<ParameterValue> {
                Some(match v {
                    toml::Value::Float(f) => ParameterValue::Float64(*f),
                    toml::Value::Integer(i) => ParameterValue::Integer(*i),
                    toml::Value::Boolean(b) => ParameterValue::Bool(*b),
                    toml::Value::String(s) => ParameterValue::String(s.clone()),
                    toml::Value::Array(a) => ParameterValue::Array(a.iter().filter_map(value).collect()),
                    _ => return None,
                })
            }
            fn walk(prefix: &str, t: &toml::Table, out: &mut Vec<Parameter>) {
                for (k, v) in t {
                    let name = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                    match v {
                        toml::Value::Table(inner) => walk(&name, inner, out),
                        v => {
                            let r#type = matches!(v, toml::Value::Float(_)).then_some(ParameterType::Float64);
                            out.push(Parameter { name, r#type, value: value(v) });
                        }
                    }
                }
            }
            let mut out = Vec::new();
            if let Ok(t) = scenario_toml.parse::<toml::Table>() {
                walk("", &t, &mut out);
            }
            Self(out)
        }

        fn named(&self, names: &[String]) -> Vec<Parameter> {
            self.0.iter().filter(|p| names.is_empty() || names.contains(&p.name)).cloned().collect()
        }
    }

    impl ParameterHandler for ScenarioParameters {
        fn get(
            &self,
            _client: AnyClient,
            names: Vec<String>,
            _request_id: Option<String>,
            responder: GetParametersResponder,
        ) {
            responder.respond(self.named(&names));
        }

        fn set(
            &self,
            _client: AnyClient,
            parameters: Vec<Parameter>,
            _request_id: Option<String>,
            responder: SetParametersResponder,
        ) {
            let names: Vec<String> = parameters.into_iter().map(|p| p.name).collect();
            responder.respond(self.named(&names));
        }
    }

    impl FoxgloveFeed {
        /// Starts the server on `opts.addr` for `axis` and its thread; `server_info` is advertised
        /// to every client (the scenario, the mode). Says on stderr where it listens.
        pub fn start(
            opts: &FoxgloveOptions,
            axis: &str,
            dt_s: f64,
            server_info: HashMap<String, String>,
        ) -> Result<Self, FoxgloveStartError> {
            let ctx = Context::new();
            let pending = Arc::new(Pending::default());
            let parameters =
                Arc::new(ScenarioParameters::of(server_info.get("scenario.toml").map_or("", String::as_str)));
            let server = WebSocketServer::new()
                .name("servo-loop monitor")
                .bind(opts.addr.ip().to_string(), opts.addr.port())
                .context(&ctx)
                .server_info(server_info)
                .message_backlog_size(CLIENT_BACKLOG)
                .listener(pending.clone())
                .parameter_handler(parameters)
                .start_blocking()
                .map_err(|source| FoxgloveStartError::Server { addr: opts.addr, source })?;
            let port = server.port();
            let every = opts.every_for(dt_s);
            let scope = if opts.addr.ip().is_loopback() {
                "loopback only; --foxglove 0.0.0.0:PORT to serve other machines"
            } else {
                "every interface of that address: anyone who reaches it sees the run"
            };
            eprintln!(
                "monitor: Foxglove live view on ws://{}:{port} ({scope}); every {every}. state and command",
                opts.addr.ip()
            );
            let schema = file_descriptor_set();
            let proto = |name: &str, leaf: Topic| {
                ChannelBuilder::new(topic(axis, leaf))
                    .context(&ctx)
                    .message_encoding("protobuf")
                    .schema(Schema::new(format!("{PACKAGE}.{name}"), "protobuf", schema.clone()))
                    .build_raw()
            };
            let json = |leaf: &str| {
                ChannelBuilder::new(format!("/servo/{axis}/{leaf}"))
                    .context(&ctx)
                    .message_encoding("json")
                    .schema(Schema::new(leaf.to_owned(), "jsonschema", &br#"{"type":"object"}"#[..]))
                    .build_raw()
            };
            let built = (|| {
                Ok::<_, foxglove::FoxgloveError>(Channels {
                    _ctx: ctx.clone(),
                    state: proto("State", Topic::State)?,
                    command: proto("Command", Topic::Command)?,
                    latency: json("latency")?,
                    counters: json("counters")?,
                    estimates: json("estimates")?,
                })
            })();
            let channels = built.map_err(|source| FoxgloveStartError::Server { addr: opts.addr, source })?;
            let (tx, rx) = sync_channel(LIVE_SLOTS);
            let addr = format!("{}:{port}", opts.addr.ip());
            let thread = std::thread::Builder::new()
                .name("foxglove".to_owned())
                .spawn(move || serve(&rx, &channels, &pending, addr, every, server))
                .map_err(FoxgloveStartError::Thread)?;
            Ok(Self {
                tx: Some(tx),
                thread: Some(thread),
                every,
                dropped_states: 0,
                dropped_commands: 0,
                dropped_reports: 0,
            })
        }

        fn offer(&self, item: Item) -> bool {
            // Full: the server thread is behind. Disconnected: it ended. Never a wait.
            self.tx.as_ref().is_some_and(|tx| {
                !matches!(tx.try_send(item), Err(TrySendError::Full(_) | TrySendError::Disconnected(_)))
            })
        }

        /// A state as it came, if its `seq` is a multiple of the decimation; never waits.
        #[inline]
        pub fn offer_state(&mut self, state: RecordedState) {
            if state.sample.seq.is_multiple_of(self.every) && !self.offer(Item::State(state)) {
                self.dropped_states += 1;
            }
        }

        /// A command as it came, as [`FoxgloveFeed::offer_state`] (a command that answers no
        /// state, `seq` NONE, is not sent).
        #[inline]
        pub fn offer_command(&mut self, command: RecordedCommand) {
            let seq = command.sample.seq;
            if seq != common::sample::NONE
                && seq.is_multiple_of(self.every)
                && !self.offer(Item::Command(command))
            {
                self.dropped_commands += 1;
            }
        }

        /// The report as it stands (once a second): latency, counters, estimates.
        pub fn offer_report(&mut self, report: Report) {
            if !self.offer(Item::Report(Box::new(report))) {
                self.dropped_reports += 1;
            }
        }

        /// Stops the server (after what is queued is sent) and returns its counts.
        pub fn finish(mut self) -> FoxgloveCounts {
            self.tx.take();
            let mut counts = self.thread.take().and_then(|t| t.join().ok()).unwrap_or_default();
            let reports = self.dropped_reports;
            for (leaf, n) in [
                ("state", self.dropped_states),
                ("command", self.dropped_commands),
                ("latency", reports),
                ("counters", reports),
                ("estimates", reports),
            ] {
                *counts.dropped.entry(leaf.to_owned()).or_default() += n;
            }
            counts
        }
    }

    impl Drop for FoxgloveFeed {
        fn drop(&mut self) {
            self.tx.take();
            if let Some(t) = self.thread.take() {
                let _ = t.join();
            }
        }
    }

    const LEAVES: [&str; 5] = ["state", "command", "latency", "counters", "estimates"];

    /// The server thread's side: each topic's latest message (for a client that subscribes
    /// mid-run) and what it sent.
    struct Served<'a> {
        all: [&'a Arc<RawChannel>; 5],
        latest: [Vec<u8>; 5],
        sent: [u64; 5],
    }

    impl Served<'_> {
        fn log(&mut self, i: usize, bytes: &[u8], time: u64) {
            self.all[i].log_with_meta(bytes, PartialMetadata::with_log_time(time));
            self.latest[i].clear();
            self.latest[i].extend_from_slice(bytes);
            self.sent[i] += 1;
        }
    }

    /// What the server thread does until the monitor lets go of its sender.
    fn serve(
        rx: &Receiver<Item>,
        ch: &Channels,
        pending: &Pending,
        addr: String,
        every: u64,
        server: foxglove::WebSocketServerHandle,
    ) -> FoxgloveCounts {
        // Off the loop: its allocations are not the drain's.
        common::alloc_count::exempt_this_thread();
        let mut counts = FoxgloveCounts { addr, every, ..FoxgloveCounts::default() };
        let mut served = Served {
            all: [&ch.state, &ch.command, &ch.latency, &ch.counters, &ch.estimates],
            latest: Default::default(),
            sent: [0; 5],
        };
        let mut buf = Vec::with_capacity(512);
        loop {
            match rx.try_recv() {
                Ok(Item::State(s)) => {
                    encode(&STATE_FIELDS, &state_words(&s), &mut buf);
                    served.log(0, &buf, s.sample.t_publish_ns);
                }
                Ok(Item::Command(c)) => {
                    encode(&COMMAND_FIELDS, &command_words(&c), &mut buf);
                    served.log(1, &buf, c.sample.t_publish_ns);
                }
                Ok(Item::Report(r)) => {
                    // Stamped with the newest state's clock (CLOCK_MONOTONIC, as the samples'
                    // log times), so that it plots on the same time axis.
                    let now = common::rt::monotonic_ns();
                    served.log(2, &serde_json::to_vec(&r.latency_ns).unwrap_or_default(), now);
                    served.log(3, &serde_json::to_vec(&r.counters).unwrap_or_default(), now);
                    served.log(4, &serde_json::to_vec(&r.estimates).unwrap_or_default(), now);
                }
                Err(TryRecvError::Disconnected) => break,
                Err(TryRecvError::Empty) => std::thread::sleep(WAKE_INTERVAL),
            }
            let news: Vec<_> = pending.0.lock().map(|mut p| std::mem::take(&mut *p)).unwrap_or_default();
            for (channel, sink) in news {
                counts.subscriptions += 1;
                if let Some(i) = served.all.iter().position(|c| c.id() == channel) {
                    if !served.latest[i].is_empty() {
                        served.all[i].log_to_sink(&served.latest[i], sink);
                    }
                }
            }
        }
        for (i, leaf) in LEAVES.iter().enumerate() {
            counts.sent.insert((*leaf).to_owned(), served.sent[i]);
            counts.dropped.insert((*leaf).to_owned(), 0);
        }
        // Closes every connection with a close frame and waits for it: the monitor is ending.
        server.stop().wait_blocking();
        counts
    }
}

/// Without the `foxglove` feature: `--foxglove` is refused at start-up, by name.
#[cfg(not(feature = "foxglove"))]
mod absent {
    use super::{FoxgloveCounts, FoxgloveOptions, FoxgloveStartError};
    use crate::record::{RecordedCommand, RecordedState};
    use crate::Report;
    use std::collections::HashMap;

    /// Never made: [`FoxgloveFeed::start`] refuses.
    #[derive(Debug)]
    pub struct FoxgloveFeed(());

    impl FoxgloveFeed {
        /// Refuses: this build has no server.
        pub fn start(
            _opts: &FoxgloveOptions,
            _axis: &str,
            _dt_s: f64,
            _server_info: HashMap<String, String>,
        ) -> Result<Self, FoxgloveStartError> {
            Err(FoxgloveStartError::NotBuilt)
        }

        /// Nothing to offer to.
        pub fn offer_state(&mut self, _state: RecordedState) {}

        /// Nothing to offer to.
        pub fn offer_command(&mut self, _command: RecordedCommand) {}

        /// Nothing to offer to.
        pub fn offer_report(&mut self, _report: Report) {}

        /// Nothing was sent.
        pub fn finish(self) -> FoxgloveCounts {
            FoxgloveCounts::default()
        }
    }
}
