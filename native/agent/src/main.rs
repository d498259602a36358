//! `phalanx-agent`: one Phalanx follower in Rust, a drop-in for `python -m agents` (the same
//! flags and `PHALANX_*` variables), with no Python at run time. It executes the per-tick law
//! of the design file `phalanx up` hands over (`--design FILE`, `tick_maps`: docs/protocol.md),
//! re-implements the one rule that is not data — the realtime input policy
//! (`phalanx/core/policy.py`; `cargo test` replays `docs/protocol/policy_cases.json`) — and
//! speaks protocol 1 in lockstep and realtime.
//!
//! ```text
//!     phalanx-agent paper-case1 --id 3 --run R --connect tcp/127.0.0.1:7447 --design d.json \
//!         [--mode lockstep|realtime] [--rate HZ|auto] [--duration S] ...
//! ```
//!
//! `phalanx up SCENARIO --native agents` starts one per follower. A nonlinear method (`paper`)
//! has no per-tick law: its agents stay Python. Exit codes: 0 (also on SIGTERM/SIGINT, within
//! well under 2 s), 1 a failure at run time, 2 a usage error (one line).

mod agent;
mod clock;
mod input_policy;
mod law;
mod node;
mod scenario;
#[cfg(test)]
mod scratch;
mod settings;
mod wire;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use zenoh::sample::Sample;
use zenoh::Wait;

use agent::{Agent, Ctx, Ended, Loop, PROBE_TICKS};
use law::DesignFile;
use node::{log, Node};
use settings::{Epoch, Mode, Rate, Settings};

/// Set by SIGTERM/SIGINT; every wait of the loops looks at it at least every 50 ms.
static STOP: AtomicBool = AtomicBool::new(false);
/// Before closing: let the last messages leave the tx queues (`node.LINGER_S`).
const LINGER: Duration = Duration::from_millis(300);

/// A failure: its line, and the exit code (2: a usage error, as the Python agent's).
struct Fail(String, i32);

fn usage(e: String) -> Fail {
    Fail(e, 2)
}

fn stop_on_signals() -> std::io::Result<()> {
    let mut signals = signal_hook::iterator::Signals::new([
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGINT,
    ])?;
    std::thread::spawn(move || {
        for _ in signals.forever() {
            STOP.store(true, Ordering::Relaxed);
        }
    });
    Ok(())
}

/// The law of this agent at `dt` from the design file (read again: `phalanx up` writes the law
/// at the rate `--rate auto` picks before it broadcasts the epoch).
fn load_agent(s: &Settings, ctx: &Ctx) -> Result<Agent, Fail> {
    let path = s.design.as_deref().ok_or_else(|| {
        usage(
            "--design FILE is required: the design file `phalanx up` writes holds this agent's per-tick law \
             (or env PHALANX_DESIGN)"
                .to_owned(),
        )
    })?;
    let design = DesignFile::read(path).map_err(usage)?;
    if !design.scenario.is_empty() && design.scenario != ctx.scenario.name {
        return Err(usage(format!(
            "--design {}: computed for another scenario ('{}'), not this '{}': stale; let `phalanx up` write it again",
            path.display(),
            design.scenario,
            ctx.scenario.name
        )));
    }
    let law = design
        .law(s.id, ctx.dt)
        .map_err(|e| usage(format!("--design {}: {e}", path.display())))?;
    if law.method != ctx.method {
        return Err(usage(format!(
            "--method {}: the design file's per-tick law is method '{}' (give the run's method)",
            ctx.method, law.method
        )));
    }
    Ok(Agent::new(law, &ctx.scenario, &ctx.method))
}

/// The realtime epoch: `--epoch`, else the one `phalanx up` broadcasts on `epoch` (an `EpochMsg`,
/// with the run's rate and dt), else now (warned). A `phalanx up` of another protocol version is
/// refused.
fn epoch(node: &Node, s: &Settings) -> Result<(f64, Option<f64>), Fail> {
    match s.epoch {
        Epoch::At(e) => return Ok((e, None)),
        Epoch::Now => return Ok((clock::now(), None)),
        Epoch::Auto => {}
    }
    let (tx, rx) = mpsc::channel::<Result<(f64, Option<f64>), String>>();
    let sub = node
        .session
        .declare_subscriber(node.key(&["epoch"]))
        .callback(
            move |smp: Sample| match wire::epoch_in(&smp.payload().to_bytes()) {
                Ok(m) => {
                    let _ = tx.send(Ok((m.epoch, m.rate_hz)));
                }
                Err(problem) if problem.contains("speaks protocol version") => {
                    let _ = tx.send(Err(problem));
                }
                Err(_) => {} // malformed: not an epoch
            },
        )
        .wait()
        .map_err(|e| Fail(format!("cannot subscribe to the epoch: {e}"), 1))?;
    let end = Instant::now() + Duration::from_secs_f64(s.start_timeout);
    let got = loop {
        if STOP.load(Ordering::Relaxed) {
            break None;
        }
        let left = end.saturating_duration_since(Instant::now());
        if left.is_zero() {
            break None;
        }
        match rx.recv_timeout(left.min(Duration::from_millis(50))) {
            Ok(r) => break Some(r),
            Err(mpsc::RecvTimeoutError::Timeout) => continue,
            Err(mpsc::RecvTimeoutError::Disconnected) => break None,
        }
    };
    let _ = sub.undeclare().wait();
    match got {
        Some(Ok(e)) => Ok(e),
        Some(Err(problem)) => Err(usage(problem)),
        None => {
            if !STOP.load(Ordering::Relaxed) {
                log(
                    &node.who,
                    &format!(
                        "no epoch from `phalanx up` within {} s: using this process's clock (give --epoch to share one)",
                        s.start_timeout
                    ),
                );
            }
            Ok((clock::now(), None))
        }
    }
}

/// Subscribe, declare the token, run one mode's loop on `node` (the run or the probe).
fn serve(
    node: &mut Node,
    ctx: Ctx,
    s: &Settings,
    realtime: bool,
    awaited: &[(String, String)],
) -> Result<Ended, Fail> {
    if !realtime {
        let agent = load_agent(s, &ctx)?;
        let mut lp = Loop::new(node, ctx, s, agent, &STOP).map_err(|e| Fail(e, 1))?;
        lp.node
            .ready(awaited, s.start_timeout, &STOP)
            .map_err(|e| Fail(e, 1))?;
        return Ok(lp.lockstep());
    }
    // realtime: the law is the one at the rate the epoch says (--rate auto: read again then);
    // the subscriptions are up before the token, as always
    let placeholder = load_agent(s, &ctx)?;
    let mut lp = Loop::new(node, ctx, s, placeholder, &STOP).map_err(|e| Fail(e, 1))?;
    lp.node
        .ready(awaited, s.start_timeout, &STOP)
        .map_err(|e| Fail(e, 1))?;
    let (epoch, rate) = epoch(lp.node, s)?;
    if STOP.load(Ordering::Relaxed) {
        return Ok(Ended::Stopped);
    }
    if s.probing() {
        let rate = rate.filter(|r| *r > 0.0).ok_or_else(|| {
            usage(
                "--rate auto: no rate came with the epoch; it is picked by `phalanx up` (or the compose router) \
                 from the probe: give --rate HZ when running a process alone"
                    .to_owned(),
            )
        })?;
        lp.ctx = lp.ctx.at_rate(Some(rate), None);
    } else if let Some(rate) = rate {
        // `RunTiming.started`: a process given its rate refuses an epoch of another one
        let dt = 1.0 / rate;
        if (dt - lp.ctx.dt).abs() > 1e-9 * lp.ctx.dt.abs() {
            return Err(usage(format!(
                "the epoch from `phalanx up` is for a run at {rate} Hz (dt = {dt} s) but this process ticks at {} Hz \
                 (dt = {} s): give every process the same --rate",
                1.0 / lp.ctx.dt,
                lp.ctx.dt
            )));
        }
    }
    lp.agent = load_agent(s, &lp.ctx)?;
    Ok(lp.realtime(epoch))
}

fn run(s: &Settings) -> Result<(), Fail> {
    let sc = scenario::load(&s.scenario).map_err(usage)?;
    if !sc.follower_ids.is_empty() && !sc.follower_ids.contains(&s.id) {
        let ids: Vec<String> = sc.follower_ids.iter().map(|i| i.to_string()).collect();
        return Err(usage(format!(
            "agent {}: not a follower of scenario '{}' (followers: {})",
            s.id,
            sc.name,
            ids.join(", ")
        )));
    }
    // the method: --method, else the design file's (its law is the run's; the scenario's own
    // method is the Python agent's default, and `phalanx up` always says --method when it differs)
    let design_method = match &s.design {
        Some(path) => DesignFile::read(path).map_err(usage)?.method().to_owned(),
        None => sc.method.clone(),
    };
    let method = s.method.clone().unwrap_or(design_method);
    let ctx = Ctx::new(sc, method, s.sample, s.duration);
    let ctx = match (s.mode, s.rate) {
        (Mode::Realtime, Rate::Hz(r)) => ctx.at_rate(Some(r), None),
        _ => ctx,
    };
    // every check that needs no network first: a bad design file is one line, before Zenoh
    let probe_ctx = ctx.at_rate(None, Some(PROBE_TICKS as f64 * ctx.base_dt));
    load_agent(s, &ctx)?;
    let cfg = node::zenoh_config(s).map_err(usage)?;
    zenoh::init_log_from_env_or("error");
    let session = zenoh::open(cfg)
        .wait()
        .map_err(|e| usage(format!("cannot open the Zenoh session: {e}")))?;
    if let Some(hb) = &s.heartbeat {
        node::heartbeat(hb);
    }
    let mut main_node = Node::new(&session, &s.run, s.id).map_err(|e| Fail(e, 1))?;
    let result = (|| {
        if s.probing() {
            // the --rate auto probe: the same process, lockstep, PROBE_TICKS ticks at the
            // scenario's dt, under a run id of its own
            let mut probe =
                Node::new(&session, &format!("{}-probe", s.run), s.id).map_err(|e| Fail(e, 1))?;
            let ended = serve(&mut probe, probe_ctx.clone(), s, false, &[])?;
            drop(probe);
            if ended == Ended::Stopped {
                return Ok(());
            }
        }
        serve(
            &mut main_node,
            ctx.clone(),
            s,
            s.mode == Mode::Realtime,
            &s.await_for,
        )
        .map(|_| ())
    })();
    // the last word, also after SIGTERM or an error: what was published
    main_node.publish_counts();
    std::thread::sleep(LINGER);
    result
}

fn main() {
    let env = settings::process_env();
    let s = match settings::from_args(std::env::args(), &env) {
        Ok(s) => s,
        Err((text, 0)) => {
            print!("{text}");
            std::process::exit(0);
        }
        Err((line, code)) => {
            eprintln!("phalanx-agent: error: {line}");
            std::process::exit(code);
        }
    };
    if let Err(e) = stop_on_signals() {
        eprintln!("phalanx-agent: error: cannot handle SIGTERM: {e}");
        std::process::exit(1);
    }
    match run(&s) {
        // exit without closing the session (Python's os._exit after the linger): the links close
        // with the process, and a swarm stopping at once does not wait for each runtime to wind down
        Ok(()) => std::process::exit(0),
        Err(Fail(line, code)) => {
            eprintln!("phalanx-agent: error: {line}");
            std::process::exit(code);
        }
    }
}
