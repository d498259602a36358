//! What a realtime agent feeds its controller at tick k, given what arrived when: the one rule
//! this agent re-implements instead of executing it from data. The definition is
//! `phalanx/core/policy.py` (`InputPolicy`, `PolicyConfig`); its decisions on seeded arrival
//! patterns are `docs/protocol/policy_cases.json`, which the tests below replay and must match
//! exactly (sources, y^c values, deliveries, acceptances, counters).
//!
//! - y^c(k) in hand: use it.
//! - only an earlier y^c(j), j < k, and k − j ≤ `stale_ticks`: hold its innovation,
//!   y^c = ŷ(k) + (y^c(j) − ŷ(j)); older, or none yet at start-up: predict only (y^c = ŷ(k)).
//! - the adversary's token gone, or nothing for `sensor_hold_s`: the raw sensor (`fallback`).
//! - the delivery: the newest one stamped at or before k, if it is slot k's or younger than
//!   `net_hold_s`; else none (`net_timeouts`).

use std::collections::{BTreeMap, VecDeque};

use crate::wire::{count, Counters};

/// Python's `round` (ties to even), which every `int(round(x))` of the reference uses.
pub fn round_py(x: f64) -> i64 {
    x.round_ties_even() as i64
}

/// The agent's patience (`PolicyConfig`).
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyConfig {
    pub dt: f64,
    /// no y^c for this long: fall back to the raw sensor
    pub sensor_hold_s: f64,
    /// a delivery older than this is not used (default max(0.25 s, 20 dt))
    pub net_hold_s: Option<f64>,
    /// a late y^c older than this many ticks is not used (default max(2, 0.02 s / dt))
    pub stale_ticks: Option<i64>,
    /// false: predict only on a tick without a fresh y^c
    pub hold_innovation: bool,
}

impl PolicyConfig {
    pub fn new(dt: f64) -> Self {
        PolicyConfig {
            dt,
            sensor_hold_s: 1.0,
            net_hold_s: None,
            stale_ticks: None,
            hold_innovation: true,
        }
    }

    pub fn net_hold(&self) -> f64 {
        self.net_hold_s
            .unwrap_or_else(|| f64::max(0.25, 20.0 * self.dt))
    }

    pub fn stale(&self) -> i64 {
        self.stale_ticks
            .unwrap_or_else(|| i64::max(2, round_py(0.02 / self.dt)))
    }
}

/// Where a tick's y^c came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    Measured,
    Held,
    Predict,
    Raw,
}

impl Source {
    #[cfg(test)]
    pub fn name(self) -> &'static str {
        match self {
            Source::Measured => "measured",
            Source::Held => "held",
            Source::Predict => "predict",
            Source::Raw => "raw",
        }
    }
}

/// The inputs of one tick: the y^c the controller sees, the delivery it hears, and why.
#[derive(Clone, Debug)]
pub struct TickInputs<D> {
    pub yc: Vec<f64>,
    pub delivery: Option<D>,
    pub source: Source,
}

impl<D> TickInputs<D> {
    pub fn fallback(&self) -> bool {
        self.source == Source::Raw
    }
}

const DELIVERIES_KEPT: usize = 256;

/// Arrivals in ([`InputPolicy::measured`], [`InputPolicy::delivered`]), one [`TickInputs`] per
/// tick out. Times are seconds on one clock; `start_s` is when the agent began ticking. The
/// counters it keeps are the caller's (`measured`, `deliveries`, `stale`, `late_measurements`,
/// `held_innovation_ticks`, `stale_measurement_ticks`, `fallback_ticks`, `net_timeouts`).
pub struct InputPolicy<D> {
    pub cfg: PolicyConfig,
    pub start_s: f64,
    m: Option<(i64, Vec<f64>, f64)>,
    d: VecDeque<(i64, D, f64)>,
    newest_d: i64,
    predicted: BTreeMap<i64, Vec<f64>>,
    used: i64,
}

pub const POLICY_COUNTERS: [&str; 8] = [
    "measured",
    "deliveries",
    "stale",
    "late_measurements",
    "held_innovation_ticks",
    "stale_measurement_ticks",
    "fallback_ticks",
    "net_timeouts",
];

impl<D: Clone> InputPolicy<D> {
    /// A policy counting into `counters` (its counters set to 0 where absent, as `__post_init__`).
    pub fn new(cfg: PolicyConfig, start_s: f64, counters: &mut Counters) -> Self {
        for c in POLICY_COUNTERS {
            counters.entry(c.to_owned()).or_insert(0);
        }
        InputPolicy {
            cfg,
            start_s,
            m: None,
            d: VecDeque::with_capacity(DELIVERIES_KEPT),
            newest_d: -1,
            predicted: BTreeMap::new(),
            used: -1,
        }
    }

    /// y^c(tick) arrived at recv_s; false when it is older than one already held (stale).
    pub fn measured(&mut self, tick: i64, yc: &[f64], recv_s: f64, c: &mut Counters) -> bool {
        count(c, "measured");
        if self.m.as_ref().is_none_or(|m| tick >= m.0) {
            self.m = Some((tick, yc.to_vec(), recv_s));
            return true;
        }
        count(c, "stale");
        false
    }

    /// netem's delivery of slot `tick` arrived at recv_s; false when older than the newest.
    pub fn delivered(&mut self, tick: i64, delivery: D, recv_s: f64, c: &mut Counters) -> bool {
        count(c, "deliveries");
        if self.d.len() == DELIVERIES_KEPT {
            self.d.pop_front();
        }
        self.d.push_back((tick, delivery, recv_s));
        if tick >= self.newest_d {
            self.newest_d = tick;
            return true;
        }
        count(c, "stale");
        false
    }

    /// Both of tick k's inputs are in (the agent may stop waiting).
    pub fn complete(&self, k: i64) -> bool {
        self.m.as_ref().is_some_and(|m| m.0 >= k) && self.newest_d >= k
    }

    pub fn latest_measured_tick(&self) -> Option<i64> {
        self.m.as_ref().map(|m| m.0)
    }

    /// The inputs of tick k at time now_s; `y_pred` is the estimator's read-out ŷ(k) (so
    /// ỹ = y^c − ŷ), `y_raw` the true sensor (the fallback).
    pub fn inputs(
        &mut self,
        k: i64,
        now_s: f64,
        y_pred: &[f64],
        y_raw: &[f64],
        adversary_alive: bool,
        c: &mut Counters,
    ) -> TickInputs<D> {
        let hold = self.cfg.sensor_hold_s;
        self.predicted.insert(k, y_pred.to_vec());
        if self.predicted.len() > 512 {
            let keep_from = *self
                .predicted
                .keys()
                .rev()
                .nth(255)
                .expect("more than 512 keys");
            self.predicted = self.predicted.split_off(&keep_from);
        }
        let gone = !adversary_alive && (self.m.is_some() || now_s - self.start_s > hold);
        let (yc, source) = match &self.m {
            Some((j, myc, recv)) if !gone && now_s - recv <= hold => {
                let j = *j;
                let out = if j == k {
                    (myc.clone(), Source::Measured)
                } else if self.cfg.hold_innovation
                    && j < k
                    && self.predicted.contains_key(&j)
                    && k - j <= self.cfg.stale()
                {
                    let pj = &self.predicted[&j];
                    let yc = (0..y_pred.len())
                        .map(|i| y_pred[i] + (myc[i] - pj[i]))
                        .collect();
                    count(c, "held_innovation_ticks");
                    if j > self.used {
                        count(c, "late_measurements");
                    }
                    (yc, Source::Held)
                } else {
                    count(c, "stale_measurement_ticks");
                    (y_pred.to_vec(), Source::Predict)
                };
                self.used = self.used.max(j);
                out
            }
            None if !gone && now_s - self.start_s <= hold => {
                count(c, "stale_measurement_ticks"); // not yet a y^c: predict only
                (y_pred.to_vec(), Source::Predict)
            }
            _ => {
                count(c, "fallback_ticks");
                (y_raw.to_vec(), Source::Raw)
            }
        };
        let delivery = self.delivery(k, now_s, c);
        TickInputs {
            yc,
            delivery,
            source,
        }
    }

    fn delivery(&self, k: i64, now_s: f64, c: &mut Counters) -> Option<D> {
        for (dk, msg, recv) in self.d.iter().rev() {
            if *dk <= k {
                if *dk == k || now_s - recv <= self.cfg.net_hold() {
                    return Some(msg.clone());
                }
                break;
            }
        }
        count(c, "net_timeouts");
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;

    const CASES: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../docs/protocol/policy_cases.json"
    );

    fn floats(v: &Value) -> Vec<f64> {
        v.as_array()
            .expect("a list of numbers")
            .iter()
            .map(|x| x.as_f64().expect("a number"))
            .collect()
    }

    fn config(c: &Value) -> PolicyConfig {
        PolicyConfig {
            dt: c["dt"].as_f64().unwrap(),
            sensor_hold_s: c["sensor_hold_s"].as_f64().unwrap(),
            net_hold_s: Some(c["net_hold_s"].as_f64().unwrap()),
            stale_ticks: Some(c["stale_ticks"].as_i64().unwrap()),
            hold_innovation: c["hold_innovation"].as_bool().unwrap(),
        }
    }

    /// Replay one case of the table; returns the number of decisions checked.
    fn replay(case: &Value) -> usize {
        let name = case["name"].as_str().unwrap();
        let mut c = Counters::new();
        let cfg = config(&case["config"]);
        let mut pol: InputPolicy<i64> =
            InputPolicy::new(cfg, case["config"]["start_s"].as_f64().unwrap(), &mut c);
        let mut checked = 0;
        for (n, ev) in case["events"].as_array().unwrap().iter().enumerate() {
            let at = format!("case '{name}', event {n}");
            if let Some(m) = ev.get("measured") {
                let got = pol.measured(
                    m[0].as_i64().unwrap(),
                    &floats(&m[1]),
                    m[2].as_f64().unwrap(),
                    &mut c,
                );
                assert_eq!(got, ev["accepted"].as_bool().unwrap(), "{at}: accepted");
            } else if let Some(d) = ev.get("delivered") {
                let tick = d[0].as_i64().unwrap();
                let got = pol.delivered(tick, tick, d[1].as_f64().unwrap(), &mut c);
                assert_eq!(got, ev["accepted"].as_bool().unwrap(), "{at}: accepted");
            } else if let Some(k) = ev.get("complete") {
                let got = pol.complete(k.as_i64().unwrap());
                assert_eq!(got, ev["expect"].as_bool().unwrap(), "{at}: complete");
            } else if let Some(i) = ev.get("inputs") {
                let inp = pol.inputs(
                    i[0].as_i64().unwrap(),
                    i[1].as_f64().unwrap(),
                    &floats(&i[2]),
                    &floats(&i[3]),
                    i[4].as_bool().unwrap(),
                    &mut c,
                );
                let want = &ev["expect"];
                assert_eq!(
                    inp.source.name(),
                    want["source"].as_str().unwrap(),
                    "{at}: source"
                );
                let yc = floats(&want["yc"]);
                assert_eq!(inp.yc.len(), yc.len(), "{at}: yc size");
                for (g, w) in inp.yc.iter().zip(&yc) {
                    // the same operations in the same order: the same doubles
                    assert!(
                        g == w || (g - w).abs() <= 1e-15 * f64::max(1.0, w.abs()),
                        "{at}: yc {g} != {w}"
                    );
                }
                assert_eq!(inp.delivery, want["delivery"].as_i64(), "{at}: delivery");
                checked += 1;
            } else {
                panic!("{at}: an event of no known kind: {ev}");
            }
        }
        let want: Counters = serde_json::from_value(case["counters"].clone()).unwrap();
        assert_eq!(c, want, "case '{name}': counters");
        checked
    }

    #[test]
    fn replays_the_reference_policy_cases() {
        let text = std::fs::read_to_string(CASES).expect("docs/protocol/policy_cases.json");
        let table: Value = serde_json::from_str(&text).unwrap();
        assert_eq!(table["format"], "phalanx-policy-cases/1");
        let cases = table["cases"].as_array().unwrap();
        assert!(cases.len() >= 10, "the table has {} cases", cases.len());
        let mut sources = std::collections::BTreeSet::new();
        for case in cases {
            assert!(replay(case) > 0);
            for ev in case["events"].as_array().unwrap() {
                if let Some(s) = ev["expect"].get("source") {
                    sources.insert(s.as_str().unwrap().to_owned());
                }
            }
        }
        // the table exercises every decision (else the replay proves less than it says)
        assert_eq!(
            sources.into_iter().collect::<Vec<_>>(),
            ["held", "measured", "predict", "raw"]
        );
    }

    #[test]
    fn defaults_as_policy_py() {
        let c = PolicyConfig::new(0.001);
        assert_eq!((c.net_hold(), c.stale()), (0.25, 20));
        let c = PolicyConfig::new(0.05);
        assert_eq!((c.net_hold(), c.stale()), (1.0, 2));
        // round half to even, as Python: 0.02 / 0.008 = 2.5 -> 2
        assert_eq!(PolicyConfig::new(0.008).stale(), 2);
        assert_eq!(round_py(2.5), 2);
        assert_eq!(round_py(3.5), 4);
    }

    #[test]
    fn held_innovation_and_fallback() {
        let mut c = Counters::new();
        let mut p: InputPolicy<i64> = InputPolicy::new(PolicyConfig::new(0.01), 0.0, &mut c);
        // nothing yet: predict only
        let i = p.inputs(0, 0.008, &[1.0, 2.0], &[9.0, 9.0], true, &mut c);
        assert_eq!(
            (i.source, i.yc.clone(), i.delivery),
            (Source::Predict, vec![1.0, 2.0], None)
        );
        assert!(p.measured(0, &[1.5, 2.5], 0.009, &mut c));
        assert!(p.delivered(0, 0, 0.009, &mut c));
        // tick 1 without its own y^c: y^c(0)'s innovation (0.5, 0.5) on ŷ(1)
        let i = p.inputs(1, 0.018, &[3.0, 4.0], &[9.0, 9.0], true, &mut c);
        assert_eq!(
            (i.source, i.yc.clone(), i.delivery),
            (Source::Held, vec![3.5, 4.5], Some(0))
        );
        assert!(!p.measured(-1, &[0.0, 0.0], 0.019, &mut c), "older: stale");
        // the adversary gone: the raw sensor
        let i = p.inputs(2, 0.028, &[3.0, 4.0], &[9.0, 8.0], false, &mut c);
        assert_eq!((i.source, i.yc.clone()), (Source::Raw, vec![9.0, 8.0]));
        assert!(i.fallback());
        assert_eq!(
            (
                c["held_innovation_ticks"],
                c["late_measurements"],
                c["stale"],
                c["fallback_ticks"]
            ),
            (1, 1, 1, 1)
        );
    }
}
