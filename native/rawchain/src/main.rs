//! The raw Zenoh floor of the lockstep message path, in Rust: `bench/raw_chain.py` with the same
//! processes, keys, payloads, start barrier and Zenoh config, and no Python anywhere. What the
//! Python chain measures minus what this one measures is the interpreter's share; what this one
//! measures is the machine's (the kernel's wake-ups and Zenoh's own work).
//!
//! ```text
//!     agent i   --sensor/i-->  adversary  --measured/i-->  agent i
//!     agent i   --estimate/i--> netem (waits for all)  --net/i--> agent i, --netem/topology-->
//!     leader    --leader/0-->   netem;   leader advances on netem/topology
//! ```
//!
//! `phalanx-rawchain ROLE --n N --run RUN --connect EP [--id I] [--ticks T] [--pace HZ]`, one
//! process per role and agent, exactly as `raw_chain.py` (which also has `--path`, the Python
//! receive path under test; here there is one path: a callback on Zenoh's receive thread into a
//! channel read by the main thread, like the Python `direct` path). Every key is under
//! `raw/<RUN>/`. A Rust process and a Python one are interchangeable in any role.
//! `RAW_ZENOH_SET='{"key": value, ...}'` inserts Zenoh config keys, as in `raw_chain.py`.
//! SIGTERM exits 0 (the bench stops the adversary, which never ends by itself, that way).

use std::collections::{HashMap, HashSet};
use std::process::ExitCode;
use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant};

use clap::{Parser, ValueEnum};
use serde::{Deserialize, Serialize};
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::{Config, Session, Wait};

/// The roles of a lockstep run (one process each; agents one per `--id`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Role {
    Agent,
    Adversary,
    Netem,
    Leader,
}

impl Role {
    /// The role's name in keys (`raw/<run>/alive/<role>/<id>`), as `raw_chain.py` spells it.
    fn name(self) -> &'static str {
        match self {
            Role::Agent => "agent",
            Role::Adversary => "adversary",
            Role::Netem => "netem",
            Role::Leader => "leader",
        }
    }
}

/// `raw_chain.py`'s command line, less `--path`.
#[derive(Parser, Debug)]
#[command(
    name = "phalanx-rawchain",
    about = "The raw Zenoh floor of Phalanx's lockstep message path"
)]
struct Args {
    #[arg(value_enum)]
    role: Role,
    /// Number of agents in the chain.
    #[arg(long)]
    n: u32,
    /// This agent's id (1..=N); 0 for the other roles.
    #[arg(long, default_value_t = 0)]
    id: u32,
    /// Run id: every key is under raw/<RUN>/.
    #[arg(long)]
    run: String,
    /// The Zenoh endpoint to connect to (the bench's session listens there).
    #[arg(long)]
    connect: String,
    /// Ticks to run.
    #[arg(long, default_value_t = 2000)]
    ticks: u64,
    /// Leader: at most this many ticks/s (0: as fast as it goes).
    #[arg(long, default_value_t = 0.0)]
    pace: f64,
}

// ---- the payloads: the same JSON fields (and, from serde_json, the same bytes) as orjson's ----

/// agent -> sensor/i, estimate/i and telemetry/i (one payload for all three, as in Python).
#[derive(Serialize)]
struct AgentMsg {
    agent: u32,
    tick: u64,
    t: f64,
    y: [f64; 2],
    zeta: [f64; 2],
}

/// One neighbour's state in a netem delivery.
#[derive(Serialize)]
struct NetInput {
    src: u32,
    weight: f64,
    state: [f64; 2],
}

/// netem -> net/i: tick k's inputs of agent i.
#[derive(Serialize)]
struct NetMsg {
    tick: u64,
    inputs: [NetInput; 1],
}

/// netem -> topology: tick k delivered (the leader's and the bench's clock).
#[derive(Serialize)]
struct TopologyMsg {
    tick: u64,
}

/// leader -> leader/0.
#[derive(Serialize)]
struct LeaderMsg {
    tick: u64,
    x: [f64; 2],
}

/// The one field every process reads back.
#[derive(Deserialize)]
struct Tick {
    tick: u64,
}

fn agent_payload(agent: u32, tick: u64) -> Vec<u8> {
    let m = AgentMsg {
        agent,
        tick,
        t: 0.0,
        y: [0.123456789, -1.23456789],
        zeta: [0.5, -0.25],
    };
    serde_json::to_vec(&m).expect("a plain struct serialises")
}

fn net_payload(tick: u64) -> Vec<u8> {
    let m = NetMsg {
        tick,
        inputs: [NetInput {
            src: 1,
            weight: 1.0,
            state: [0.5, -0.25],
        }],
    };
    serde_json::to_vec(&m).expect("a plain struct serialises")
}

fn topology_payload(tick: u64) -> Vec<u8> {
    serde_json::to_vec(&TopologyMsg { tick }).expect("a plain struct serialises")
}

fn leader_payload(tick: u64) -> Vec<u8> {
    serde_json::to_vec(&LeaderMsg {
        tick,
        x: [1.0, -1.0],
    })
    .expect("a plain struct serialises")
}

/// The tick of a received message; a message without one is an error (Python's KeyError).
fn tick_of(key: &str, payload: &[u8]) -> zenoh::Result<u64> {
    match serde_json::from_slice::<Tick>(payload) {
        Ok(t) => Ok(t.tick),
        Err(e) => Err(format!("a message on {key} without a tick: {e}").into()),
    }
}

/// `role/id` of a liveliness key `raw/<run>/alive/<role>/<id>` (its last two segments).
fn role_id(key: &str) -> String {
    let parts: Vec<&str> = key.rsplitn(3, '/').collect();
    match parts.as_slice() {
        [id, role, ..] => format!("{role}/{id}"),
        _ => key.to_owned(),
    }
}

/// netem's barrier: tick k is complete when `need` messages (N estimates and the leader's) of
/// tick k have arrived; ticks complete in order, and an early tick's messages wait their turn.
struct TickBarrier {
    need: usize,
    next: u64,
    pending: HashMap<u64, usize>,
}

impl TickBarrier {
    fn new(need: usize) -> Self {
        TickBarrier {
            need,
            next: 0,
            pending: HashMap::new(),
        }
    }

    /// Count one message of `tick`; returns the ticks it completed, in order.
    fn arrive(&mut self, tick: u64) -> Vec<u64> {
        *self.pending.entry(tick).or_insert(0) += 1;
        let mut done = Vec::new();
        while self.pending.get(&self.next) == Some(&self.need) {
            self.pending.remove(&self.next);
            done.push(self.next);
            self.next += 1;
        }
        done
    }
}

// ---- Zenoh: the config, subscriptions into one channel, publishers, the start barrier ----

/// What every subscription of a process delivers to its main thread: (key, payload).
type Inbox = mpsc::Receiver<(String, Vec<u8>)>;

/// The chain's Zenoh config: a peer, multicast scouting off, `open()` not waiting for declares
/// (a random 500 ms otherwise), connected to the bench's endpoint and listening on a free
/// loopback port (so the peers mesh by gossip); then `RAW_ZENOH_SET`'s experiments.
fn zenoh_config(connect: &str) -> zenoh::Result<Config> {
    let mut c = Config::default();
    c.insert_json5("mode", r#""peer""#)?;
    c.insert_json5("scouting/multicast/enabled", "false")?;
    c.insert_json5("open/return_conditions/declares", "false")?;
    c.insert_json5("connect/endpoints", &serde_json::to_string(&[connect])?)?;
    c.insert_json5("listen/endpoints", r#"["tcp/127.0.0.1:0"]"#)?;
    if let Ok(extra) = std::env::var("RAW_ZENOH_SET") {
        let map: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&extra)?;
        for (key, value) in map {
            c.insert_json5(&key, &value.to_string())?;
        }
    }
    Ok(c)
}

/// Subscribe `key` with a callback (run on Zenoh's receive thread) that only forwards the sample.
fn subscribe(
    s: &Session,
    key: String,
    tx: &mpsc::Sender<(String, Vec<u8>)>,
) -> zenoh::Result<zenoh::pubsub::Subscriber<()>> {
    let tx = tx.clone();
    let sub = s
        .declare_subscriber(key)
        .callback(move |smp: Sample| {
            // the receiver lives as long as the process; a send can only fail while it exits
            let _ = tx.send((
                smp.key_expr().as_str().to_owned(),
                smp.payload().to_bytes().into_owned(),
            ));
        })
        .wait()?;
    Ok(sub)
}

fn publisher(s: &Session, key: String) -> zenoh::Result<Publisher<'static>> {
    s.declare_publisher(key)
        .congestion_control(CongestionControl::Block)
        .wait()
}

/// Block until every `role/id` in `want` holds a liveliness token under `root/alive/`.
fn wait_alive(s: &Session, root: &str, want: &HashSet<String>) -> zenoh::Result<()> {
    let (tx, rx) = mpsc::channel::<String>();
    let live = s
        .liveliness()
        .declare_subscriber(format!("{root}/alive/**"))
        .history(true)
        .callback(move |smp: Sample| {
            let _ = tx.send(smp.key_expr().as_str().to_owned());
        })
        .wait()?;
    let mut seen = HashSet::new();
    while !want.is_subset(&seen) {
        seen.insert(role_id(&rx.recv()?));
    }
    live.undeclare().wait()?;
    Ok(())
}

fn put(p: &Publisher<'_>, payload: Vec<u8>) -> zenoh::Result<()> {
    p.put(payload).wait()
}

/// One process of the chain, from the session's opening to its last tick.
fn run(a: &Args) -> zenoh::Result<()> {
    let s = zenoh::open(zenoh_config(&a.connect)?).wait()?;
    let root = format!("raw/{}", a.run);
    let ids: Vec<u32> = (1..=a.n).collect();
    let (tx, inbox): (_, Inbox) = mpsc::channel();
    let mut subs = Vec::new();
    // each role's subscriptions, then its publishers (kept alive: a dropped one is undeclared)
    let mut pubs: HashMap<String, Publisher<'static>> = HashMap::new();
    let mut pub_at = |suffix: String| -> zenoh::Result<()> {
        pubs.insert(suffix.clone(), publisher(&s, format!("{root}/{suffix}"))?);
        Ok(())
    };
    match a.role {
        Role::Agent => {
            subs.push(subscribe(&s, format!("{root}/measured/{}", a.id), &tx)?);
            subs.push(subscribe(&s, format!("{root}/net/{}", a.id), &tx)?);
            for topic in ["sensor", "estimate", "telemetry"] {
                pub_at(format!("{topic}/{}", a.id))?;
            }
        }
        Role::Adversary => {
            subs.push(subscribe(&s, format!("{root}/sensor/*"), &tx)?);
            for i in &ids {
                pub_at(format!("measured/{i}"))?;
            }
        }
        Role::Netem => {
            subs.push(subscribe(&s, format!("{root}/estimate/*"), &tx)?);
            subs.push(subscribe(&s, format!("{root}/leader/*"), &tx)?);
            for i in &ids {
                pub_at(format!("net/{i}"))?;
            }
            pub_at("topology".to_owned())?;
        }
        Role::Leader => {
            subs.push(subscribe(&s, format!("{root}/topology"), &tx)?);
            pub_at("leader/0".to_owned())?;
        }
    }
    let pubs = pubs;
    let pubk = |suffix: &str| &pubs[suffix];
    let _token = s
        .liveliness()
        .declare_token(format!("{root}/alive/{}/{}", a.role.name(), a.id))
        .wait()?;

    // wait for everyone (the same barrier as netem's start in a Phalanx run): netem for every
    // agent, the leader, the adversary and the bench; agents and the leader for netem and the
    // adversary (and so their subscriptions) to be up
    match a.role {
        Role::Netem => {
            let mut want: HashSet<String> = ids.iter().map(|i| format!("agent/{i}")).collect();
            want.extend(["leader/0", "adversary/0", "bench/0"].map(String::from));
            wait_alive(&s, &root, &want)?;
        }
        Role::Agent | Role::Leader => {
            wait_alive(
                &s,
                &root,
                &["netem/0", "adversary/0"].map(String::from).into(),
            )?;
        }
        Role::Adversary => {}
    }

    match a.role {
        Role::Agent => {
            let (ps, pe, pt) = (
                pubk(&format!("sensor/{}", a.id)),
                pubk(&format!("estimate/{}", a.id)),
                pubk(&format!("telemetry/{}", a.id)),
            );
            for k in 0..a.ticks {
                let b = agent_payload(a.id, k);
                put(ps, b.clone())?;
                put(pe, b.clone())?;
                // tick k's measured/i (through the adversary) and net/i (from netem)
                let mut got = 0;
                while got < 2 {
                    let (key, v) = inbox.recv()?;
                    if tick_of(&key, &v)? == k {
                        got += 1;
                    }
                }
                put(pt, b)?;
            }
        }
        Role::Adversary => loop {
            // relay sensor/i to measured/i unchanged, until SIGTERM
            let (key, v) = inbox.recv()?;
            let id = key.rsplit('/').next().unwrap_or_default();
            match pubs.get(&format!("measured/{id}")) {
                Some(p) => put(p, v)?,
                None => return Err(format!("a sensor message from an unknown agent: {key}").into()),
            }
        },
        Role::Netem => {
            let mut barrier = TickBarrier::new(a.n as usize + 1);
            let ptop = pubk("topology");
            let mut k = 0;
            while k < a.ticks {
                let (key, v) = inbox.recv()?;
                for done in barrier.arrive(tick_of(&key, &v)?) {
                    let out = net_payload(done);
                    for i in &ids {
                        put(pubk(&format!("net/{i}")), out.clone())?;
                    }
                    put(ptop, topology_payload(done))?;
                    k = done + 1;
                }
            }
        }
        Role::Leader => {
            let pl = pubk("leader/0");
            let t0 = Instant::now();
            for k in 0..a.ticks {
                if a.pace > 0.0 {
                    let due = t0 + Duration::from_secs_f64(k as f64 / a.pace);
                    let now = Instant::now();
                    if due > now {
                        thread::sleep(due - now);
                    }
                }
                put(pl, leader_payload(k))?;
                loop {
                    let (key, v) = inbox.recv()?;
                    if tick_of(&key, &v)? == k {
                        break;
                    }
                }
            }
        }
    }
    // let the last puts leave, as raw_chain.py does; the process then exits without closing
    // the session (Python's os._exit(0))
    thread::sleep(Duration::from_millis(300));
    for sub in subs {
        sub.undeclare().wait()?;
    }
    Ok(())
}

/// SIGTERM exits 0 at once, from a thread of its own (the main thread may be blocked in recv).
fn exit_on_sigterm() -> std::io::Result<()> {
    let mut signals = signal_hook::iterator::Signals::new([signal_hook::consts::SIGTERM])?;
    thread::spawn(move || {
        if signals.forever().next().is_some() {
            std::process::exit(0);
        }
    });
    Ok(())
}

fn main() -> ExitCode {
    let a = Args::parse(); // a bad command line: one message and exit 2, as argparse
    if let Err(e) = exit_on_sigterm() {
        eprintln!("phalanx-rawchain: cannot handle SIGTERM: {e}");
        return ExitCode::FAILURE;
    }
    zenoh::init_log_from_env_or("error");
    match run(&a) {
        Ok(()) => std::process::exit(0),
        Err(e) => {
            eprintln!("phalanx-rawchain {}/{}: {e}", a.role.name(), a.id);
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<Args, clap::Error> {
        Args::try_parse_from(std::iter::once("phalanx-rawchain").chain(args.iter().copied()))
    }

    #[test]
    fn command_line_as_raw_chain_py() {
        let a = parse(&[
            "agent",
            "--n",
            "6",
            "--run",
            "r1",
            "--connect",
            "tcp/127.0.0.1:7447",
            "--id",
            "3",
        ])
        .unwrap();
        assert_eq!(
            (a.role, a.n, a.id, a.run.as_str()),
            (Role::Agent, 6, 3, "r1")
        );
        assert_eq!(a.connect, "tcp/127.0.0.1:7447");
        assert_eq!((a.ticks, a.pace), (2000, 0.0), "raw_chain.py's defaults");
        let a = parse(&[
            "leader",
            "--n=2",
            "--run=r",
            "--connect=e",
            "--ticks",
            "50",
            "--pace",
            "100",
        ])
        .unwrap();
        assert_eq!(
            (a.role, a.id, a.ticks, a.pace),
            (Role::Leader, 0, 50, 100.0)
        );
        for role in ["agent", "adversary", "netem", "leader"] {
            assert_eq!(
                parse(&[role, "--n", "1", "--run", "r", "--connect", "e"])
                    .unwrap()
                    .role
                    .name(),
                role
            );
        }
    }

    #[test]
    fn bad_command_lines_are_refused() {
        assert!(
            parse(&["router", "--n", "1", "--run", "r", "--connect", "e"]).is_err(),
            "unknown role"
        );
        assert!(
            parse(&["agent", "--run", "r", "--connect", "e"]).is_err(),
            "--n is required"
        );
        assert!(
            parse(&["agent", "--n", "1", "--connect", "e"]).is_err(),
            "--run is required"
        );
        assert!(
            parse(&["agent", "--n", "1", "--run", "r"]).is_err(),
            "--connect is required"
        );
        assert!(parse(&["agent", "--n", "x", "--run", "r", "--connect", "e"]).is_err());
        let e = parse(&[
            "agent",
            "--n",
            "1",
            "--run",
            "r",
            "--connect",
            "e",
            "--path",
            "fifo",
        ])
        .unwrap_err();
        assert_eq!(e.exit_code(), 2, "a user error exits 2, as argparse");
    }

    #[test]
    fn payloads_are_orjsons_bytes() {
        // what raw_chain.py's orjson.dumps writes for the same tick, byte for byte
        assert_eq!(
            agent_payload(3, 7),
            br#"{"agent":3,"tick":7,"t":0.0,"y":[0.123456789,-1.23456789],"zeta":[0.5,-0.25]}"#
        );
        assert_eq!(
            net_payload(7),
            br#"{"tick":7,"inputs":[{"src":1,"weight":1.0,"state":[0.5,-0.25]}]}"#
        );
        assert_eq!(topology_payload(7), br#"{"tick":7}"#);
        assert_eq!(leader_payload(7), br#"{"tick":7,"x":[1.0,-1.0]}"#);
    }

    #[test]
    fn every_payload_reads_back_its_tick() {
        for b in [
            agent_payload(1, 42),
            net_payload(42),
            topology_payload(42),
            leader_payload(42),
        ] {
            assert_eq!(tick_of("k", &b).unwrap(), 42);
        }
        let e = tick_of("raw/r/sensor/1", b"{\"x\": 1}").unwrap_err();
        assert!(
            e.to_string().contains("raw/r/sensor/1 without a tick"),
            "{e}"
        );
    }

    #[test]
    fn liveliness_keys_name_role_and_id() {
        assert_eq!(role_id("raw/r1/alive/agent/3"), "agent/3");
        assert_eq!(role_id("raw/r1/alive/bench/0"), "bench/0");
    }

    #[test]
    fn netem_barrier_completes_ticks_in_order() {
        let mut b = TickBarrier::new(3); // two agents and the leader
        assert!(b.arrive(0).is_empty());
        assert!(b.arrive(1).is_empty(), "an early tick 1 message waits");
        assert!(b.arrive(0).is_empty());
        assert_eq!(b.arrive(0), vec![0]);
        assert!(b.arrive(1).is_empty());
        assert_eq!(b.arrive(1), vec![1]);
        // tick 3 filled before tick 2: both complete when 2 does
        for _ in 0..3 {
            b.arrive(3);
        }
        b.arrive(2);
        b.arrive(2);
        assert_eq!(b.arrive(2), vec![2, 3]);
        assert!(b.pending.is_empty());
    }
}
