//! One follower: its state z, the law it steps with ([`crate::law`]), its messages, and its
//! tick loop in both modes — `agents/logic.py` and `agents/node.py`, behaviour for behaviour.
//!
//! Subscribes `measured/<i>` (y^c from the adversary) and `net/<i>` (netem's deliveries);
//! publishes `sensor/<i>`, `estimate/<i>`, `telemetry/<i>` (on the sample grid and the last
//! tick), `status/agent/<i>` (once a second), the token `alive/agent/<i>` and, as it stops,
//! `published/agent/<i>`.
//!
//! Lockstep: publish ζ(k) then y(k); wait for y^c(k) and delivery(k), re-publishing both on a
//! stall (50 ms, doubling to 1 s); a process that is gone is not waited for, a silent one times
//! out (the sensor after `--sensor-timeout`, netem after twice `--tick-timeout`); step; a
//! delivery two slots ahead means netem went on without us: jump. Realtime: tick on the epoch,
//! wait up to `--input-wait`·dt for the inputs, let [`crate::input_policy`] decide, step, send ζ(k+1)
//! at once stamped k+1; a backlog is read newest-first; ticks missed are stepped without waiting.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use crate::clock::{self, Latency, Ticker};
use crate::input_policy::{round_py, InputPolicy, PolicyConfig};
use crate::law::Law;
use crate::node::{log, Counted, Item, Node, Tag};
use crate::scenario::ScenarioInfo;
use crate::settings::Settings;
use crate::wire::{self, count, Checker, Counters, Delivery, Measured};

const RESEND_S: f64 = 0.05;
const RESEND_MAX_S: f64 = 1.0;
/// realtime: step at most this many missed ticks; beyond, jump (a stalled process)
const CATCH_UP_MAX: i64 = 1000;
/// `--rate auto`: lockstep ticks of the probe (`phalanx/shell/context.py` PROBE_TICKS)
pub const PROBE_TICKS: i64 = 300;

/// `phalanx.core.scenario.sample_every`: telemetry every round(sample_s / dt) ticks, every tick when dt is longer.
pub fn sample_every(sample_s: f64, dt: f64) -> i64 {
    round_py(sample_s / dt).max(1)
}

/// The run as this process sees it (`phalanx/shell/context.py` SwarmContext).
#[derive(Clone, Debug)]
pub struct Ctx {
    pub scenario: ScenarioInfo,
    pub method: String,
    pub dt: f64,
    pub every: i64,
    pub last_tick: Option<i64>,
    pub base_dt: f64,
    pub sample_given: Option<f64>,
    pub duration: Option<f64>,
}

impl Ctx {
    pub fn new(
        sc: ScenarioInfo,
        method: String,
        sample: Option<f64>,
        duration: Option<f64>,
    ) -> Ctx {
        let base = sc.dt;
        Ctx {
            scenario: sc,
            method,
            dt: base,
            every: 1,
            last_tick: None,
            base_dt: base,
            sample_given: sample,
            duration,
        }
        .at_rate(None, None)
    }

    /// The same run ticking at `rate_hz` (None: the scenario's dt); `duration` overrides
    /// --duration (the probe).
    pub fn at_rate(&self, rate_hz: Option<f64>, duration: Option<f64>) -> Ctx {
        let dt = match rate_hz {
            Some(r) => 1.0 / r,
            None => self.base_dt,
        };
        let every = sample_every(self.sample_given.unwrap_or(self.scenario.sample_s), dt);
        let last_tick = duration.or(self.duration).map(|d| round_py(d / dt));
        Ctx {
            dt,
            every,
            last_tick,
            ..self.clone()
        }
    }

    pub fn on_grid(&self, k: i64) -> bool {
        k % self.every == 0 || self.last_tick.is_some_and(|l| k >= l)
    }
}

/// The state and the step of follower i (`agents/logic.py` AgentLogic).
pub struct Agent {
    pub law: Law,
    pub z: Vec<f64>,
    pub checker: Checker,
    pub method: String,
    pub topology: String,
    pub fallback: bool,
    pub diverged: i64,
}

impl Agent {
    pub fn new(law: Law, sc: &ScenarioInfo, method: &str) -> Agent {
        let id = law.id;
        let known_src: BTreeSet<i64> = sc
            .follower_ids
            .iter()
            .chain(&sc.leader_ids)
            .copied()
            .chain(law.sources.iter().copied())
            .filter(|&s| s != id)
            .collect();
        Agent {
            z: law.z0.clone(),
            checker: Checker {
                id,
                p: law.p,
                r: law.r,
                known_src,
            },
            method: method.to_owned(),
            law,
            topology: String::new(),
            fallback: false,
            diverged: 0,
        }
    }

    /// The plant's true y_i (the sensor).
    pub fn output(&self) -> Vec<f64> {
        self.law.readouts.y.mul(&self.z)
    }

    /// ŷ = C x̂ + ŷ^a at this tick (the innovation is y^c − ŷ).
    pub fn predicted_output(&self) -> Vec<f64> {
        self.law.readouts.yhat.mul(&self.z)
    }

    pub fn zeta(&self) -> Vec<f64> {
        self.law.readouts.zeta.mul(&self.z)
    }

    /// What the telemetry of this tick reports: the topology heard, whether y^c was missing.
    pub fn set_inputs_seen(&mut self, delivery: Option<&Delivery>, fallback: bool) {
        self.fallback = fallback;
        self.topology = delivery.map(|d| d.topology.clone()).unwrap_or_default();
    }

    /// Advance one tick with y^c and the delivered neighbour states.
    pub fn step(&mut self, yc: &[f64], delivery: Option<&Delivery>) {
        let mut s = vec![0.0; self.law.r];
        let mut d = 0.0;
        if let Some(dl) = delivery {
            for li in &dl.inputs {
                for (acc, x) in s.iter_mut().zip(&li.state) {
                    *acc += li.weight * x;
                }
                d += li.weight;
            }
        }
        self.z = self.law.step(&self.z, yc, &s, d);
        if !self.z.iter().all(|v| v.is_finite()) {
            self.diverged += 1;
        }
    }

    pub fn sensor(&self, k: i64, t: f64) -> Vec<u8> {
        wire::encode(&wire::Sensor {
            kind: "sensor",
            agent: self.law.id,
            tick: k as u64,
            t,
            y: &self.output(),
        })
    }

    pub fn estimate(&self, k: i64, t: f64) -> Vec<u8> {
        wire::encode(&wire::Estimate {
            kind: "estimate",
            agent: self.law.id,
            tick: k as u64,
            t,
            zeta: &self.zeta(),
        })
    }

    /// The evaluation record of the state *at* tick k.
    pub fn telemetry(&self, k: i64, t: f64, counters: &Counters) -> Vec<u8> {
        let ro = &self.law.readouts;
        let z = &self.z;
        // a method without an attack estimate reports zeros (Swarm.attack_estimate), not nothing
        let ya_hat = if ro.ya_hat.rows == 0 {
            vec![0.0; self.law.p]
        } else {
            ro.ya_hat.mul(z)
        };
        wire::encode(&wire::Telemetry {
            kind: "telemetry",
            agent: self.law.id,
            tick: k as u64,
            t,
            method: &self.method,
            y: ro.y.mul(z),
            yh: ro.yh.mul(z),
            zeta: ro.zeta.mul(z),
            xhat: ro.xhat.mul(z),
            ya_hat,
            eps_hat: ro.eps_hat.mul(z),
            u: ro.u.mul(z),
            topology: &self.topology,
            fallback: self.fallback,
            counters,
        })
    }
}

/// A parsed input of either kind.
enum Msg {
    M(Measured),
    D(Delivery),
}

impl Msg {
    fn tick(&self) -> i64 {
        match self {
            Msg::M(m) => m.tick as i64,
            Msg::D(d) => d.tick as i64,
        }
    }
    fn t(&self) -> f64 {
        match self {
            Msg::M(m) => m.t,
            Msg::D(d) => d.t,
        }
    }
}

/// How a run of the loop ended.
#[derive(Debug, PartialEq, Eq)]
pub enum Ended {
    /// its last tick
    Done,
    /// SIGTERM/SIGINT
    Stopped,
}

enum Wait {
    Ready,
    Jump(i64),
    Stopped,
}

/// The agent's tick loop in both modes (the Zenoh side of [`Agent`]).
pub struct Loop<'a> {
    pub node: &'a mut Node,
    pub ctx: Ctx,
    pub s: &'a Settings,
    pub agent: Agent,
    stop: &'a AtomicBool,
    pub_sensor: Counted,
    pub_est: Counted,
    pub_tel: Counted,
    lat_sensor: Latency,
    lat_neigh: Latency,
    input_age: Latency,
    ticker: Option<Ticker>,
    // realtime
    policy: Option<InputPolicy<Delivery>>,
    epoch: f64,
    sent_at: HashMap<i64, f64>,
    ahead: i64,
    was_fallback: bool,
}

impl<'a> Loop<'a> {
    /// Subscribe, declare the publishers (before the token: routes are up by tick 0).
    pub fn new(
        node: &'a mut Node,
        ctx: Ctx,
        s: &'a Settings,
        agent: Agent,
        stop: &'a AtomicBool,
    ) -> Result<Loop<'a>, String> {
        let i = s.id.to_string();
        node.subscribe(node.key(&["measured", &i]), Tag::Measured)?;
        node.subscribe(node.key(&["net", &i]), Tag::Delivery)?;
        let pub_sensor = node.publisher(node.key(&["sensor", &i]))?;
        let pub_est = node.publisher(node.key(&["estimate", &i]))?;
        let pub_tel = node.publisher(node.key(&["telemetry", &i]))?;
        for c in [
            "dropped_bad",
            "stale",
            "fallback_ticks",
            "net_timeouts",
            "resends",
            "measured",
            "deliveries",
        ] {
            node.counters.entry(c.to_owned()).or_insert(0);
        }
        Ok(Loop {
            node,
            ctx,
            s,
            agent,
            stop,
            pub_sensor,
            pub_est,
            pub_tel,
            lat_sensor: Latency::default(),
            lat_neigh: Latency::default(),
            input_age: Latency::default(),
            ticker: None,
            policy: None,
            epoch: 0.0,
            sent_at: HashMap::new(),
            ahead: 60,
            was_fallback: false,
        })
    }

    fn stopped(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    fn c(&mut self) -> &mut Counters {
        &mut self.node.counters
    }

    fn publish_inputs(&mut self, k: i64) {
        // ζ first: netem waits for every agent's, the longer path of a lockstep tick
        let t = k as f64 * self.ctx.dt;
        let e = self.agent.estimate(k, t);
        self.node.put(&self.pub_est, e);
        let y = self.agent.sensor(k, t);
        self.node.put(&self.pub_sensor, y);
    }

    fn put_telemetry(&mut self, k: i64, t: f64) {
        let b = self.agent.telemetry(k, t, &self.node.counters);
        self.node.put(&self.pub_tel, b);
    }

    /// Validate an item (a malformed or foreign message is dropped and counted).
    fn parse(&mut self, item: &Item) -> Option<Msg> {
        let parsed = match item.tag {
            Tag::Measured => self.agent.checker.measured(&item.payload).map(Msg::M),
            Tag::Delivery => self.agent.checker.delivery(&item.payload).map(Msg::D),
        };
        let msg = match parsed {
            Ok(m) => m,
            Err(why) => {
                self.node
                    .drops
                    .drop_msg(&mut self.node.counters, &item.key, &why);
                return None;
            }
        };
        // every data message is stamped t = tick · dt (docs/protocol.md)
        if let Some(why) = wire::stamp_problem(msg.tick() as u64, msg.t(), self.ctx.dt, None) {
            self.node
                .drops
                .drop_msg(&mut self.node.counters, &item.key, &why);
            return None;
        }
        Some(msg)
    }

    fn status(&mut self, k: i64, force: bool) {
        if self.agent.diverged > 0 {
            let d = self.agent.diverged;
            self.c().insert("diverged".to_owned(), d);
        }
        let flipped = self.ticker.as_mut().is_some_and(|t| t.load.changed());
        if !self.node.status_due(force, flipped) {
            return;
        }
        let mut stats: BTreeMap<String, f64> = BTreeMap::new();
        for (name, lat) in [
            ("sensor_to_controller", &self.lat_sensor),
            ("neighbour", &self.lat_neigh),
            ("input_age", &self.input_age),
        ] {
            stats.extend(lat.stats(name));
        }
        stats.insert("superseded".to_owned(), self.node.inbox.superseded as f64);
        if let Some(t) = self.ticker.as_mut() {
            let r = t.load.report();
            stats.insert("ticks".to_owned(), r.ticks as f64);
            stats.insert("deadline_misses".to_owned(), r.misses as f64);
            stats.insert(
                "deadline_miss_ratio".to_owned(),
                r.misses as f64 / r.ticks.max(1) as f64,
            );
            stats.insert("window_miss_ratio".to_owned(), r.window_miss_ratio());
            stats.insert("overrun".to_owned(), if r.overrun { 1.0 } else { 0.0 });
            stats.insert("rate_hz".to_owned(), 1.0 / t.load.dt);
            if r.cpu_per_tick_ms.is_finite() {
                stats.insert("cpu_per_tick_ms".to_owned(), r.cpu_per_tick_ms);
            }
        }
        self.node
            .send_status(k as u64, k as f64 * self.ctx.dt, &stats);
    }

    // ---- lockstep ------------------------------------------------------------------------

    pub fn lockstep(&mut self) -> Ended {
        let t_start = Instant::now();
        let mut k = self.join_tick();
        let mut measured: BTreeMap<i64, Measured> = BTreeMap::new();
        let mut delivered: BTreeMap<i64, Delivery> = BTreeMap::new();
        self.publish_inputs(k);
        loop {
            if self.stopped() {
                return Ended::Stopped;
            }
            let t = k as f64 * self.ctx.dt;
            if let Some(last) = self.ctx.last_tick {
                if k >= last {
                    self.put_telemetry(k, t);
                    self.status(k, true);
                    return Ended::Done;
                }
            }
            match self.wait_inputs(k, &mut measured, &mut delivered, t_start) {
                Wait::Stopped => return Ended::Stopped,
                Wait::Jump(mut jump) => {
                    if let Some(last) = self.ctx.last_tick {
                        jump = jump.min(last);
                    }
                    *self.c().entry("skipped_ticks".to_owned()).or_insert(0) += jump - k;
                    k = jump;
                    self.publish_inputs(k);
                    continue;
                }
                Wait::Ready => {}
            }
            let m = measured.remove(&k);
            let dl = delivered.remove(&k);
            if m.is_none() {
                count(self.c(), "fallback_ticks");
            }
            if dl.is_none() {
                count(self.c(), "net_timeouts");
            }
            let yc = match &m {
                Some(m) => m.yc.clone(),
                None => self.agent.output(), // no y^c: the raw sensor
            };
            self.agent.set_inputs_seen(dl.as_ref(), m.is_none());
            let tel = if self.ctx.on_grid(k) {
                Some(self.agent.telemetry(k, t, &self.node.counters))
            } else {
                None
            };
            self.agent.step(&yc, dl.as_ref());
            k += 1;
            // the next tick's inputs first: they are on the critical path, the telemetry is not
            self.publish_inputs(k);
            if let Some(b) = tel {
                self.node.put(&self.pub_tel, b);
            }
            self.status(k, false);
            measured = measured.split_off(&k);
            delivered = delivered.split_off(&k);
        }
    }

    /// 0 at a fresh start; the tick after netem's latest when joining a running swarm (netem
    /// delivers to every follower at every tick, alive or not).
    fn join_tick(&mut self) -> i64 {
        let mut k = 0;
        let end = Instant::now() + std::time::Duration::from_millis(200);
        let mut early = Vec::new();
        loop {
            let left = end.saturating_duration_since(Instant::now()).as_secs_f64();
            if left <= 0.0 || self.stopped() {
                break;
            }
            let Some(item) = self.node.inbox.get(left) else {
                break;
            };
            if item.tag == Tag::Delivery {
                if let Some(msg) = self.parse(&item) {
                    k = k.max(msg.tick() + 1);
                }
            } else {
                early.push(item);
            }
        }
        self.node.inbox.put_back(early);
        if k > 0 {
            log(
                &self.node.who,
                &format!("joining a running swarm at tick {k}"),
            );
        }
        k
    }

    fn wait_inputs(
        &mut self,
        k: i64,
        measured: &mut BTreeMap<i64, Measured>,
        delivered: &mut BTreeMap<i64, Delivery>,
        t_start: Instant,
    ) -> Wait {
        let s = self.s;
        let sensor_timeout = s.sensor_timeout.unwrap_or(5.0);
        let t_tick = Instant::now();
        let mut t_sent = t_tick;
        let mut resend_s = RESEND_S;
        loop {
            if self.stopped() {
                return Wait::Stopped;
            }
            let mut have_m = measured.contains_key(&k);
            let mut have_d = delivered.contains_key(&k);
            let now = Instant::now();
            let since_start = now.duration_since(t_start).as_secs_f64();
            let since_tick = now.duration_since(t_tick).as_secs_f64();
            // before the first answer, wait for the others to start (up to --start-timeout); then
            // a process that is gone is not waited for, one that is silent for a timeout
            if !have_m {
                let starting = self.node.counters["measured"] == 0 && since_start < s.start_timeout;
                let limit = if starting {
                    s.start_timeout
                } else {
                    sensor_timeout
                };
                have_m = (!self.node.alive.is_alive("adversary", "0") && !starting)
                    || since_tick > limit;
            }
            if !have_d {
                let starting =
                    self.node.counters["deliveries"] == 0 && since_start < s.start_timeout;
                let limit = if starting {
                    s.start_timeout
                } else {
                    2.0 * s.tick_timeout
                };
                have_d =
                    (!self.node.alive.is_alive("netem", "0") && !starting) || since_tick > limit;
            }
            if have_m && have_d {
                return Wait::Ready;
            }
            if now.duration_since(t_sent).as_secs_f64() > resend_s {
                self.publish_inputs(k);
                count(self.c(), "resends");
                t_sent = now;
                resend_s = f64::min(RESEND_MAX_S, 2.0 * resend_s);
            }
            let Some(item) = self.node.inbox.get(RESEND_S) else {
                continue;
            };
            let Some(msg) = self.parse(&item) else {
                continue;
            };
            if let Msg::D(d) = &msg {
                if d.tick as i64 > k + 1 && !delivered.contains_key(&k) {
                    // netem went on two ticks ahead without us (we were counted as dropped)
                    return Wait::Jump(d.tick as i64 + 1);
                }
            }
            if msg.tick() < k || msg.tick() > k + 100_000 {
                count(self.c(), "stale");
                continue;
            }
            match msg {
                Msg::M(m) => {
                    measured.insert(m.tick as i64, m);
                    count(self.c(), "measured");
                }
                Msg::D(d) => {
                    delivered.insert(d.tick as i64, d);
                    count(self.c(), "deliveries");
                }
            }
        }
    }

    // ---- realtime ------------------------------------------------------------------------

    pub fn realtime(&mut self, epoch: f64) -> Ended {
        let (dt, last) = (self.ctx.dt, self.ctx.last_tick);
        self.ticker = Some(Ticker::new(epoch, dt));
        let cfg = PolicyConfig {
            sensor_hold_s: self.s.sensor_timeout.unwrap_or(1.0),
            hold_innovation: self.s.hold_innovation,
            ..PolicyConfig::new(dt)
        };
        self.policy = Some(InputPolicy::new(cfg, clock::now(), &mut self.node.counters));
        self.epoch = epoch;
        self.ahead = i64::max(60, round_py(0.5 / dt));
        let wait_s = self.s.input_wait * dt;
        let mut k = self.ticker().current();
        let mut estimate_sent = -1;
        while last.is_none_or(|l| k <= l) {
            clock::sleep_until(self.ticker().due(k), self.stop);
            if self.stopped() {
                return Ended::Stopped;
            }
            let t = k as f64 * dt;
            let backlog = self.node.inbox.newest(); // the newest per key, the rest superseded
            self.absorb(backlog, k);
            // the sensor is sampled now; ζ(k) normally left at the end of tick k − 1 (below)
            self.sent_at.insert(k, clock::now());
            if self.sent_at.len() > 256 {
                let mut ticks: Vec<i64> = self.sent_at.keys().copied().collect();
                ticks.sort_unstable();
                for old in &ticks[..ticks.len() - 64] {
                    self.sent_at.remove(old);
                }
            }
            let y = self.agent.sensor(k, t);
            self.node.put(&self.pub_sensor, y);
            if estimate_sent < k {
                let e = self.agent.estimate(k, t);
                self.node.put(&self.pub_est, e);
            }
            if last.is_some_and(|l| k >= l) {
                self.put_telemetry(k, t);
                break;
            }
            let deadline = self.ticker().due(k) + wait_s;
            // what arrives, one message at a time, until both inputs of tick k are in or the
            // wait is over; asleep meanwhile, woken once both may be in (node::Gate)
            self.node.gate.wait_for(Some(k));
            while !self.policy().complete(k) {
                let left = deadline - clock::now();
                if left <= 0.0 || self.stopped() {
                    break;
                }
                match self.node.inbox.get(0.0) {
                    Some(item) => self.absorb(vec![item], k),
                    None => std::thread::park_timeout(std::time::Duration::from_secs_f64(
                        left.min(0.05),
                    )),
                }
            }
            self.node.gate.wait_for(None);
            let tel = self.tick(k);
            // ζ(k + 1) is known now: send it at once, stamped k + 1, so netem holds it when
            // tick k + 1 begins (a time-triggered network); then tick k's telemetry, which is on
            // nobody's critical path
            let e = self.agent.estimate(k + 1, t + dt);
            self.node.put(&self.pub_est, e);
            estimate_sent = k + 1;
            if let Some(b) = tel {
                self.node.put(&self.pub_tel, b);
            }
            if let Some(tk) = self.ticker.as_mut() {
                tk.finished(k);
            }
            self.status(k, false);
            k = self.catch_up(k + 1, last);
            if k != estimate_sent {
                estimate_sent = -1;
            }
        }
        self.status(k, true);
        Ended::Done
    }

    fn ticker(&self) -> &Ticker {
        self.ticker.as_ref().expect("realtime has a ticker")
    }

    fn policy(&self) -> &InputPolicy<Delivery> {
        self.policy.as_ref().expect("realtime has a policy")
    }

    fn absorb(&mut self, items: Vec<Item>, k: i64) {
        let dt = self.ctx.dt;
        for item in items {
            let Some(msg) = self.parse(&item) else {
                continue;
            };
            // nothing real is that far ahead of this agent's tick; kept, it would be the
            // "newest" input for good and every real one would count as stale
            let latest = (k + self.ahead) as f64 * dt;
            if let Some(why) = wire::stamp_problem(msg.tick() as u64, msg.t(), dt, Some(latest)) {
                self.node
                    .drops
                    .drop_msg(&mut self.node.counters, &item.key, &why);
                continue;
            }
            let now = item.recv_ns as f64 * 1e-9;
            let policy = self.policy.as_mut().expect("realtime has a policy");
            match msg {
                Msg::M(m) => {
                    if let Some(sent) = self.sent_at.remove(&(m.tick as i64)) {
                        self.lat_sensor.add(now - sent);
                    }
                    policy.measured(m.tick as i64, &m.yc, now, &mut self.node.counters);
                }
                Msg::D(d) => {
                    self.lat_neigh.add(now - (self.epoch + d.t));
                    policy.delivered(d.tick as i64, d.clone(), now, &mut self.node.counters);
                }
            }
        }
    }

    /// Decide tick k's inputs, step; tick k's telemetry when k is on the grid (the state *at*
    /// tick k, for the caller to publish).
    fn tick(&mut self, k: i64) -> Option<Vec<u8>> {
        let now = clock::now();
        let y_pred = self.agent.predicted_output();
        let y_raw = self.agent.output();
        let alive = self.node.alive.is_alive("adversary", "0");
        let policy = self.policy.as_mut().expect("realtime has a policy");
        let inp = policy.inputs(k, now, &y_pred, &y_raw, alive, &mut self.node.counters);
        let latest = policy.latest_measured_tick();
        if let Some(j) = latest {
            self.input_age
                .add(now - (self.epoch + j as f64 * self.ctx.dt));
        }
        if inp.fallback() != self.was_fallback && (latest.is_some() || !inp.fallback()) {
            log(
                &self.node.who,
                if inp.fallback() {
                    "no y^c from the adversary: using the raw sensor"
                } else {
                    "y^c is back"
                },
            );
            self.was_fallback = inp.fallback();
        }
        self.agent
            .set_inputs_seen(inp.delivery.as_ref(), inp.fallback());
        let t = k as f64 * self.ctx.dt;
        let tel = self
            .ctx
            .on_grid(k)
            .then(|| self.agent.telemetry(k, t, &self.node.counters));
        self.agent.step(&inp.yc, inp.delivery.as_ref());
        tel
    }

    /// The next tick to work on: k, or the current one when the wall clock is past k (the ticks
    /// in between are stepped without waiting, so the plant keeps real time; each is a miss).
    fn catch_up(&mut self, k: i64, last: Option<i64>) -> i64 {
        let mut now = self.ticker().current();
        if let Some(l) = last {
            now = now.min(l);
        }
        if now <= k {
            return k;
        }
        let behind = now - k;
        *self.c().entry("skipped_ticks".to_owned()).or_insert(0) += behind;
        let ticker = self.ticker.as_mut().expect("realtime has a ticker");
        if behind > CATCH_UP_MAX {
            ticker.load.skipped(behind);
            return now;
        }
        ticker.load.caught_up(behind);
        let backlog = self.node.inbox.newest();
        self.absorb(backlog, now);
        for j in k..now {
            if let Some(b) = self.tick(j) {
                self.node.put(&self.pub_tel, b);
            }
        }
        now
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::law::tests::{tiny_design, write};
    use crate::law::DesignFile;

    fn tiny_agent() -> Agent {
        let (_dir, f) = write("agent-tiny.json", &tiny_design(0.01));
        let law = DesignFile::read(&f).unwrap().law(1, 0.01).unwrap();
        let sc = ScenarioInfo {
            name: "tiny".into(),
            follower_ids: vec![1, 2],
            leader_ids: vec![0],
            dt: 0.01,
            sample_s: 0.01,
            method: "resilient".into(),
        };
        Agent::new(law, &sc, "resilient")
    }

    #[test]
    fn the_grid_and_the_last_tick_as_context_py() {
        let sc = ScenarioInfo {
            name: "s".into(),
            follower_ids: vec![1],
            leader_ids: vec![0],
            dt: 0.001,
            sample_s: 0.01,
            method: "resilient".into(),
        };
        let c = Ctx::new(sc, "resilient".into(), None, Some(2.0));
        assert_eq!((c.dt, c.every, c.last_tick), (0.001, 10, Some(2000)));
        assert!(c.on_grid(20) && !c.on_grid(21) && c.on_grid(2000));
        let r = c.at_rate(Some(30.0), None);
        assert_eq!(
            (r.every, r.last_tick),
            (1, Some(60)),
            "dt longer than sample_s: every tick"
        );
        let p = c.at_rate(None, Some(PROBE_TICKS as f64 * c.base_dt));
        assert_eq!(p.last_tick, Some(PROBE_TICKS));
        assert_eq!(
            sample_every(0.025, 0.01),
            2,
            "round half to even, as Python"
        );
    }

    #[test]
    fn a_step_with_a_delivery_and_the_messages() {
        let mut a = tiny_agent();
        let d = a
            .checker
            .delivery(br#"{"agent":1,"tick":0,"t":0.0,"topology":"G1","inputs":[{"src":0,"weight":2.0,"state":[1.5]}]}"#)
            .unwrap();
        a.set_inputs_seen(Some(&d), false);
        // s = 2 · 1.5 = 3, d = 2: z = [0.5 + 0.5 + 0.125·4, (1 − 1)·2 + 0.5·3] = [1.5, 1.5]
        let tel0 = a.telemetry(0, 0.0, &Counters::new());
        a.step(&[4.0], Some(&d));
        assert_eq!(a.z, vec![1.5, 1.5]);
        let v: serde_json::Value = serde_json::from_slice(&tel0).unwrap();
        assert_eq!(v["y"], serde_json::json!([1.0]));
        assert_eq!(v["u"], serde_json::json!([0.0]));
        assert_eq!(
            v["ya_hat"],
            serde_json::json!([0.0]),
            "zeros without an attack estimate"
        );
        assert_eq!(v["xhat"], serde_json::json!([]));
        assert_eq!(
            (v["topology"].as_str(), v["method"].as_str()),
            (Some("G1"), Some("resilient"))
        );
        assert_eq!(
            a.estimate(1, 0.01),
            br#"{"kind":"estimate","agent":1,"tick":1,"t":0.01,"zeta":[1.5]}"#
        );
        assert_eq!(
            a.sensor(1, 0.01),
            br#"{"kind":"sensor","agent":1,"tick":1,"t":0.01,"y":[1.5]}"#
        );
        // sources: every follower and leader but itself
        assert_eq!(
            a.checker.known_src.iter().copied().collect::<Vec<_>>(),
            vec![0, 2]
        );
    }
}
