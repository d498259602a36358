//! Keys and messages (docs/protocol/schemas/*.json, from `phalanx/core/wire.py`), and the checks
//! the Python agent makes of what it receives (`agents/logic.py` `parse_measured`,
//! `parse_delivery`; `wire.stamp_problem`). A message that fails them is dropped and counted
//! (`dropped_bad`), never used.

use std::collections::{BTreeMap, BTreeSet};

use serde::{Deserialize, Serialize};

/// A process's counters (the `counters` of its status and telemetry).
pub type Counters = BTreeMap<String, i64>;

/// Add one to `name`.
pub fn count(c: &mut Counters, name: &str) {
    *c.entry(name.to_owned()).or_insert(0) += 1;
}

pub const ROOT: &str = "phalanx";
/// `wire.PROTOCOL_VERSION`
pub const PROTOCOL_VERSION: i64 = 2;
pub const MAX_PAYLOAD_BYTES: usize = 64 * 1024;

/// `phalanx/<run>/<parts...>`
pub fn key(run: &str, parts: &[&str]) -> String {
    let mut k = format!("{ROOT}/{run}");
    for p in parts {
        k.push('/');
        k.push_str(p);
    }
    k
}

// ---- in ----------------------------------------------------------------------------------

#[derive(Deserialize, Default, Debug, Clone, Copy, PartialEq)]
enum MeasuredKind {
    #[default]
    #[serde(rename = "measured")]
    Measured,
}

#[derive(Deserialize, Default, Debug, Clone, Copy, PartialEq)]
enum DeliveryKind {
    #[default]
    #[serde(rename = "delivery")]
    Delivery,
}

#[cfg(test)]
#[derive(Deserialize, Default, Debug, Clone, Copy, PartialEq)]
enum StatusKind {
    #[default]
    #[serde(rename = "status")]
    Status,
}

#[derive(Deserialize, Default, Debug, Clone, Copy, PartialEq)]
enum EpochKind {
    #[default]
    #[serde(rename = "epoch")]
    Epoch,
}

/// y^c_i = y_i + φ_i y^a_i, from the adversary (`MeasuredMsg`).
#[derive(Deserialize, Debug, Clone, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Measured {
    #[serde(default)]
    #[allow(dead_code)]
    kind: MeasuredKind,
    pub agent: i64,
    pub tick: u64,
    pub t: f64,
    pub yc: Vec<f64>,
    #[serde(default)]
    pub attacked: bool,
}

/// One in-neighbour's state on an active link (`LinkInput`).
#[derive(Deserialize, Debug, Clone, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LinkInput {
    pub src: i64,
    pub weight: f64,
    pub state: Vec<f64>,
    #[serde(default)]
    pub leader: bool,
}

/// What netem delivers to agent i for slot k (`DeliveryMsg`).
#[derive(Deserialize, Debug, Clone, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Delivery {
    #[serde(default)]
    #[allow(dead_code)]
    kind: DeliveryKind,
    pub agent: i64,
    pub tick: u64,
    pub t: f64,
    pub topology: String,
    pub inputs: Vec<LinkInput>,
}

/// A `StatusMsg` read back (the tests' round trip of [`Status`]; the agent reads no status since
/// protocol version 2 moved the epoch to its own message).
#[cfg(test)]
#[derive(Deserialize, Debug, Clone)]
#[serde(deny_unknown_fields)]
pub struct StatusIn {
    #[serde(default)]
    #[allow(dead_code)]
    kind: StatusKind,
    pub role: String,
    #[serde(default)]
    pub ident: i64,
    #[serde(default)]
    #[allow(dead_code)]
    tick: i64,
    #[serde(default)]
    #[allow(dead_code)]
    t: f64,
    #[serde(default)]
    #[allow(dead_code)]
    counters: BTreeMap<String, i64>,
    #[serde(default)]
    #[allow(dead_code)]
    pub stats: BTreeMap<String, f64>,
    #[serde(default = "protocol_default")]
    pub protocol: i64,
}

/// `epoch`: the realtime run's epoch, rate and dt (`EpochMsg`), from `phalanx up` or the router.
#[derive(Deserialize, Debug, Clone)]
#[serde(deny_unknown_fields)]
pub struct EpochIn {
    #[serde(default)]
    #[allow(dead_code)]
    kind: EpochKind,
    #[serde(default = "source_default")]
    pub source: String,
    pub epoch: f64,
    #[serde(default)]
    pub rate_hz: Option<f64>,
    #[serde(default)]
    pub dt: Option<f64>,
    #[serde(default)]
    #[allow(dead_code)]
    probe_ticks_per_s: Option<f64>,
    #[serde(default)]
    #[allow(dead_code)]
    probe_ticks: Option<i64>,
    #[serde(default = "protocol_default")]
    pub protocol: i64,
}

fn source_default() -> String {
    "up".to_owned()
}

fn protocol_default() -> i64 {
    PROTOCOL_VERSION
}

/// `wire.decode`'s refusals: too big, not JSON, a wrong or missing field, NaN or infinity.
fn decode<'a, T: Deserialize<'a>>(payload: &'a [u8]) -> Result<T, String> {
    if payload.len() > MAX_PAYLOAD_BYTES {
        return Err(format!(
            "payload of {} bytes exceeds {MAX_PAYLOAD_BYTES}",
            payload.len()
        ));
    }
    serde_json::from_slice(payload).map_err(|e| e.to_string())
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// What this agent accepts: its id, the sizes of its law, the sources it may hear.
#[derive(Clone, Debug)]
pub struct Checker {
    pub id: i64,
    pub p: usize,
    pub r: usize,
    /// every follower and leader of the scenario but this agent
    pub known_src: BTreeSet<i64>,
}

impl Checker {
    /// `parse_measured`: a y^c addressed to this agent, or why not.
    pub fn measured(&self, payload: &[u8]) -> Result<Measured, String> {
        let m: Measured = decode(payload)?;
        if !m.t.is_finite() || !finite(&m.yc) {
            return Err("Input should be a finite number".to_owned());
        }
        if m.agent != self.id {
            return Err(format!("for agent {}, not {}", m.agent, self.id));
        }
        if m.yc.len() != self.p {
            return Err(format!(
                "yc has {} entries, expected {}",
                m.yc.len(),
                self.p
            ));
        }
        Ok(m)
    }

    /// `parse_delivery`: netem's delivery addressed to this agent, or why not.
    pub fn delivery(&self, payload: &[u8]) -> Result<Delivery, String> {
        let d: Delivery = decode(payload)?;
        if !d.t.is_finite()
            || d.inputs
                .iter()
                .any(|li| !li.weight.is_finite() || !finite(&li.state))
        {
            return Err("Input should be a finite number".to_owned());
        }
        if d.agent != self.id {
            return Err(format!("for agent {}, not {}", d.agent, self.id));
        }
        for li in &d.inputs {
            if !self.known_src.contains(&li.src) {
                return Err(format!("input from unknown source {}", li.src));
            }
            // (as Python: `not (weight > 0)`)
            if li.state.len() != self.r
                || li.weight.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater)
            {
                return Err(format!("input from {}: bad state size or weight", li.src));
            }
        }
        Ok(d)
    }
}

/// Python's `%.6g`.
fn g6(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let exp = v.abs().log10().floor() as i32;
    if !(-4..6).contains(&exp) {
        let s = format!("{v:.5e}");
        let (mant, e) = s.split_once('e').unwrap_or((&s, "0"));
        let mant = mant.trim_end_matches('0').trim_end_matches('.');
        let e: i32 = e.parse().unwrap_or(0);
        return format!("{mant}e{}{:02}", if e < 0 { '-' } else { '+' }, e.abs());
    }
    let decimals = (5 - exp).max(0) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        s
    }
}

/// `wire.stamp_problem`: why a well-formed message's stamp cannot be used, or None. Its `t` must
/// be `tick · dt` (within dt/2) and, when `latest_ok_t` is given, not later than that.
pub fn stamp_problem(tick: u64, t: f64, dt: f64, latest_ok_t: Option<f64>) -> Option<String> {
    if (t - tick as f64 * dt).abs() > 0.5 * dt {
        return Some(format!(
            "stamped t = {} s but tick {tick} (dt = {} s)",
            g6(t),
            g6(dt)
        ));
    }
    match latest_ok_t {
        Some(latest) if t > latest => Some(format!(
            "stamped t = {} s (tick {tick}), far ahead of {latest:.3} s",
            g6(t)
        )),
        _ => None,
    }
}

/// `wire.protocol_problem`: one line when a process speaks another protocol version.
#[cfg(test)]
pub fn protocol_problem(m: &StatusIn) -> Option<String> {
    if m.protocol == PROTOCOL_VERSION {
        return None;
    }
    Some(other_version(
        &format!("{}/{}", m.role, m.ident),
        m.protocol,
    ))
}

#[cfg(test)]
pub fn status_in(payload: &[u8]) -> Result<StatusIn, String> {
    decode(payload)
}

/// An `EpochMsg`, checked as `wire.EpochMsg` checks it: a finite epoch, rate and dt together and
/// positive, rate = 1/dt. A message of another protocol version is `Err` with the refusal's line
/// when it cannot be read as this one (its fields may have changed with its version).
pub fn epoch_in(payload: &[u8]) -> Result<EpochIn, String> {
    let m: EpochIn = match decode(payload) {
        Ok(m) => m,
        Err(e) => {
            let version = serde_json::from_slice::<serde_json::Value>(payload)
                .ok()
                .and_then(|v| v.get("protocol").and_then(|p| p.as_i64()));
            return Err(match version {
                Some(v) if v != PROTOCOL_VERSION => other_version("the epoch's sender", v),
                _ => e,
            });
        }
    };
    if m.protocol != PROTOCOL_VERSION {
        return Err(other_version(
            &format!("the epoch's sender ({})", m.source),
            m.protocol,
        ));
    }
    if !m.epoch.is_finite() {
        return Err("epoch is not finite".to_owned());
    }
    match (m.rate_hz, m.dt) {
        (None, None) => {}
        (Some(r), Some(dt)) if r.is_finite() && dt.is_finite() && r > 0.0 && dt > 0.0 => {
            if ((r * dt) - 1.0).abs() > 1e-9 {
                return Err(format!("rate_hz {r} is not 1/dt (dt = {dt} s)"));
            }
        }
        _ => return Err("rate_hz and dt come together, positive (or neither)".to_owned()),
    }
    Ok(m)
}

fn other_version(who: &str, v: i64) -> String {
    format!(
        "{who} speaks protocol version {v}; this swarm speaks version {PROTOCOL_VERSION}: refused (docs/protocol.md)"
    )
}

// ---- out ---------------------------------------------------------------------------------

/// The plant's true output y_i(t_k) (`SensorMsg`).
#[derive(Serialize)]
pub struct Sensor<'a> {
    pub kind: &'static str,
    pub agent: i64,
    pub tick: u64,
    pub t: f64,
    pub y: &'a [f64],
}

/// ζ_i(t_k) (`EstimateMsg`).
#[derive(Serialize)]
pub struct Estimate<'a> {
    pub kind: &'static str,
    pub agent: i64,
    pub tick: u64,
    pub t: f64,
    pub zeta: &'a [f64],
}

/// Agent i's evaluation record of tick k (`TelemetryMsg`).
#[derive(Serialize)]
pub struct Telemetry<'a> {
    pub kind: &'static str,
    pub agent: i64,
    pub tick: u64,
    pub t: f64,
    pub method: &'a str,
    pub y: Vec<f64>,
    pub yh: Vec<f64>,
    pub zeta: Vec<f64>,
    pub xhat: Vec<f64>,
    pub ya_hat: Vec<f64>,
    pub eps_hat: Vec<f64>,
    pub u: Vec<f64>,
    pub topology: &'a str,
    pub fallback: bool,
    pub counters: &'a Counters,
}

/// A process's status line (`StatusMsg`).
#[derive(Serialize)]
pub struct Status<'a> {
    pub kind: &'static str,
    pub role: &'static str,
    pub ident: i64,
    pub tick: u64,
    pub t: f64,
    pub counters: &'a Counters,
    pub stats: &'a BTreeMap<String, f64>,
    pub protocol: i64,
}

/// The last word: per-key put counts (`PublishedMsg`).
#[derive(Serialize)]
pub struct Published<'a> {
    pub kind: &'static str,
    pub role: &'static str,
    pub ident: i64,
    pub counts: &'a BTreeMap<String, u64>,
}

/// JSON bytes (a non-finite number becomes null, which the receiver refuses, as orjson's).
pub fn encode<T: Serialize>(m: &T) -> Vec<u8> {
    serde_json::to_vec(m).expect("a message of plain fields serialises")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checker() -> Checker {
        Checker {
            id: 3,
            p: 2,
            r: 2,
            known_src: [0, 1, 2, 4, 5, 6].into_iter().collect(),
        }
    }

    #[test]
    fn what_the_python_processes_send_is_accepted() {
        // the adversary's and netem's payloads (orjson of MeasuredMsg / DeliveryMsg)
        let m = checker()
            .measured(br#"{"kind":"measured","agent":3,"tick":7,"t":0.007,"yc":[0.5,-1.25],"attacked":true}"#)
            .unwrap();
        assert_eq!(
            (m.tick, m.t, m.yc.clone(), m.attacked),
            (7, 0.007, vec![0.5, -1.25], true)
        );
        let d = checker()
            .delivery(
                br#"{"kind":"delivery","agent":3,"tick":7,"t":0.007,"topology":"G1",
                     "inputs":[{"src":1,"weight":1.0,"state":[0.1,0.2],"leader":false},
                               {"src":2,"weight":0.5,"state":[0.3,0.4]}]}"#,
            )
            .unwrap();
        assert_eq!(
            (d.topology.as_str(), d.inputs.len(), d.inputs[1].weight),
            ("G1", 2, 0.5)
        );
        // no kind: its default
        assert!(checker()
            .measured(br#"{"agent":3,"tick":0,"t":0.0,"yc":[0,1]}"#)
            .is_ok());
    }

    #[test]
    fn bad_messages_are_refused_with_a_reason() {
        let c = checker();
        let bad_m: [(&[u8], &str); 8] = [
            (b"not json", "expected"),
            (br#"[1, 2]"#, ""),
            (
                br#"{"agent":4,"tick":0,"t":0.0,"yc":[0,1]}"#,
                "for agent 4, not 3",
            ),
            (
                br#"{"agent":3,"tick":0,"t":0.0,"yc":[0,1,2]}"#,
                "yc has 3 entries, expected 2",
            ),
            (
                br#"{"agent":3,"tick":-1,"t":0.0,"yc":[0,1]}"#,
                "invalid value",
            ),
            (
                br#"{"agent":3,"tick":0,"t":0.0,"yc":[NaN,1]}"#,
                "expected value",
            ),
            (
                br#"{"agent":3,"tick":0,"t":0.0,"yc":[0,1],"extra":1}"#,
                "unknown field `extra`",
            ),
            (
                br#"{"kind":"sensor","agent":3,"tick":0,"t":0.0,"yc":[0,1]}"#,
                "unknown variant `sensor`",
            ),
        ];
        for (payload, want) in bad_m {
            let e = c.measured(payload).unwrap_err();
            assert!(
                e.contains(want),
                "{}: {e}",
                String::from_utf8_lossy(payload)
            );
        }
        let bad_d: [(&[u8], &str); 4] = [
            (br#"{"agent":3,"tick":0,"t":0.0,"topology":"G","inputs":[{"src":9,"weight":1,"state":[0,0]}]}"#,
             "input from unknown source 9"),
            (br#"{"agent":3,"tick":0,"t":0.0,"topology":"G","inputs":[{"src":3,"weight":1,"state":[0,0]}]}"#,
             "input from unknown source 3"),
            (br#"{"agent":3,"tick":0,"t":0.0,"topology":"G","inputs":[{"src":1,"weight":0,"state":[0,0]}]}"#,
             "input from 1: bad state size or weight"),
            (br#"{"agent":3,"tick":0,"t":0.0,"topology":"G","inputs":[{"src":1,"weight":1,"state":[0]}]}"#,
             "input from 1: bad state size or weight"),
        ];
        for (payload, want) in bad_d {
            assert_eq!(c.delivery(payload).unwrap_err(), want);
        }
        let big = vec![b' '; MAX_PAYLOAD_BYTES + 1];
        assert!(c.measured(&big).unwrap_err().contains("exceeds 65536"));
        assert!(c
            .measured(br#"{"agent":3,"tick":0,"t":1e999,"yc":[0,1]}"#)
            .is_err());
    }

    #[test]
    fn stamps_as_wire_py() {
        assert_eq!(stamp_problem(10, 0.01, 0.001, None), None);
        assert_eq!(
            stamp_problem(10, 0.5, 0.001, None).unwrap(),
            "stamped t = 0.5 s but tick 10 (dt = 0.001 s)"
        );
        assert_eq!(
            stamp_problem(1000, 1.0, 0.001, Some(0.5)).unwrap(),
            "stamped t = 1 s (tick 1000), far ahead of 0.500 s"
        );
        assert_eq!(g6(0.033333333), "0.0333333");
        assert_eq!(g6(1e-7), "1e-07");
        assert_eq!(g6(1234567.0), "1.23457e+06");
    }

    #[test]
    fn messages_out_are_the_schemas_fields() {
        let c: Counters = [("dropped_bad".to_owned(), 0)].into_iter().collect();
        let b = encode(&Sensor {
            kind: "sensor",
            agent: 3,
            tick: 7,
            t: 0.007,
            y: &[0.5, -0.25],
        });
        assert_eq!(
            b,
            br#"{"kind":"sensor","agent":3,"tick":7,"t":0.007,"y":[0.5,-0.25]}"#
        );
        let stats: BTreeMap<String, f64> = [("ticks".to_owned(), 5.0)].into_iter().collect();
        let b = encode(&Status {
            kind: "status",
            role: "agent",
            ident: 3,
            tick: 5,
            t: 0.005,
            counters: &c,
            stats: &stats,
            protocol: PROTOCOL_VERSION,
        });
        assert_eq!(
            b,
            br#"{"kind":"status","role":"agent","ident":3,"tick":5,"t":0.005,"counters":{"dropped_bad":0},"stats":{"ticks":5.0},"protocol":2}"#
        );
        let st = status_in(&b).unwrap();
        assert_eq!((st.role.as_str(), st.protocol), ("agent", 2));
        assert!(protocol_problem(&st).is_none());
        let other = status_in(
            br#"{"kind":"status","role":"agent","ident":4,"stats":{"ticks":1.0},"protocol":1}"#,
        )
        .unwrap();
        assert_eq!(
            protocol_problem(&other).unwrap(),
            "agent/4 speaks protocol version 1; this swarm speaks version 2: refused (docs/protocol.md)"
        );
    }

    #[test]
    fn epoch_messages_are_checked_as_python_checks_them() {
        let m = epoch_in(
            br#"{"kind":"epoch","source":"up","epoch":1.5,"rate_hz":50.0,"dt":0.02,"probe_ticks_per_s":310.0,"probe_ticks":300,"protocol":2}"#,
        )
        .unwrap();
        assert_eq!((m.epoch, m.rate_hz, m.dt), (1.5, Some(50.0), Some(0.02)));
        let own =
            epoch_in(br#"{"kind":"epoch","source":"router","epoch":2.0,"protocol":2}"#).unwrap();
        assert_eq!((own.rate_hz, own.dt), (None, None));
        assert!(
            epoch_in(br#"{"kind":"epoch","epoch":1.0,"rate_hz":50.0,"dt":0.03,"protocol":2}"#)
                .unwrap_err()
                .contains("is not 1/dt")
        );
        assert!(
            epoch_in(br#"{"kind":"epoch","epoch":1.0,"rate_hz":50.0,"protocol":2}"#)
                .unwrap_err()
                .contains("come together")
        );
        assert_eq!(
            epoch_in(br#"{"kind":"epoch","epoch":1.0,"new_field":3,"protocol":3}"#).unwrap_err(),
            "the epoch's sender speaks protocol version 3; this swarm speaks version 2: refused (docs/protocol.md)"
        );
    }
}
