//! The agent's settings: the flags the Python agent takes (`python -m agents --help`), each also
//! from its `PHALANX_*` environment variable and from a `--config FILE` (YAML or JSON, keys are the
//! setting names), in that precedence, as `phalanx/shell/settings.py` resolves them. A bad value
//! or an unknown flag is one line (`phalanx-agent: error: ...`) and exit code 2.
//!
//! Accepted and ignored, because they only concern the Python processes: `--seed` (netem's draws)
//! and `--switch-interval-s` (the interpreter's thread switch interval).

use std::collections::HashMap;
use std::path::PathBuf;

use clap::Parser;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Lockstep,
    Realtime,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Rate {
    /// 1/dt of the scenario
    Default,
    Hz(f64),
    /// a lockstep probe first; `phalanx up` picks the rate
    Auto,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Epoch {
    /// from `phalanx up` (`epoch`)
    Auto,
    Now,
    At(f64),
}

#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    pub scenario: String,
    pub connect: Vec<String>,
    pub listen: Vec<String>,
    pub zenoh_mode: String,
    pub zenoh_mode_given: bool,
    pub zenoh_config: Option<PathBuf>,
    pub secure: Option<PathBuf>,
    pub run: String,
    pub heartbeat: Option<PathBuf>,
    pub mode: Mode,
    pub rate: Rate,
    pub duration: Option<f64>,
    pub method: Option<String>,
    pub sample: Option<f64>,
    pub design: Option<PathBuf>,
    pub epoch: Epoch,
    pub await_for: Vec<(String, String)>,
    pub tick_timeout: f64,
    pub sensor_timeout: Option<f64>,
    pub start_timeout: f64,
    pub id: i64,
    pub hold_innovation: bool,
    pub input_wait: f64,
}

impl Settings {
    /// Realtime at `--rate auto`: a lockstep probe first, then the rate `phalanx up` picks.
    pub fn probing(&self) -> bool {
        self.mode == Mode::Realtime && self.rate == Rate::Auto
    }
}

/// `python -m agents`'s command line (every value as text: resolved and checked below).
#[derive(Parser, Debug, Default)]
#[command(
    name = "phalanx-agent",
    about = "One Phalanx follower in Rust: executes the per-tick law of the design file `phalanx up` hands over \
             (--design), speaks protocol 1 (docs/protocol.md). The flags are the Python agent's \
             (python -m agents); each also reads its PHALANX_* environment variable.",
    infer_long_args = true,
    args_override_self = true,
    allow_negative_numbers = true,
    disable_version_flag = true
)]
pub struct Cli {
    /// preset name or .yaml/.json scenario file (env PHALANX_SCENARIO)
    pub scenario: Option<String>,
    /// Zenoh endpoints to connect to, comma-separated; env PHALANX_ZENOH_CONNECT
    #[arg(long = "connect", value_name = "EP[,EP]")]
    pub zenoh_connect: Option<String>,
    /// Zenoh endpoints to listen on, comma-separated (default: tcp/127.0.0.1:0 when connecting); env PHALANX_ZENOH_LISTEN
    #[arg(long = "listen", value_name = "EP[,EP]")]
    pub zenoh_listen: Option<String>,
    /// Zenoh session mode: peer, client, router (default: peer); env PHALANX_ZENOH_MODE
    #[arg(long)]
    pub zenoh_mode: Option<String>,
    /// a Zenoh JSON5 config file, applied before the flags; env PHALANX_ZENOH_CONFIG
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<String>,
    /// a directory from `phalanx certs`: mutual TLS as agent-<ID> (needs the `tls` build); env PHALANX_SECURE
    #[arg(long, value_name = "DIR")]
    pub secure: Option<String>,
    /// run id: every key lives under phalanx/<run>/ (default: default); env PHALANX_RUN
    #[arg(long)]
    pub run: Option<String>,
    /// settings file (YAML or JSON; keys are these settings' names); env PHALANX_CONFIG
    #[arg(long, value_name = "FILE")]
    pub config: Option<String>,
    /// touch FILE every second (container healthchecks); env PHALANX_HEARTBEAT
    #[arg(long, value_name = "FILE")]
    pub heartbeat: Option<String>,
    /// lockstep or realtime (default: lockstep); env PHALANX_MODE
    #[arg(long)]
    pub mode: Option<String>,
    /// realtime tick rate, Hz (default 1/dt), or 'auto' (a lockstep probe, then the rate `phalanx up` picks); env PHALANX_RATE
    #[arg(long)]
    pub rate: Option<String>,
    /// stop after this much run time, s (default: run on); env PHALANX_DURATION
    #[arg(long)]
    pub duration: Option<String>,
    /// controller method (default: the design file's); env PHALANX_METHOD
    #[arg(long)]
    pub method: Option<String>,
    /// telemetry period, s (default: the scenario's sample_s); env PHALANX_SAMPLE
    #[arg(long, value_name = "S")]
    pub sample: Option<String>,
    /// the design JSON `phalanx up` wrote (its tick_maps hold this agent's law); env PHALANX_DESIGN
    #[arg(long, value_name = "FILE")]
    pub design: Option<String>,
    /// realtime: shared time origin, unix seconds; 'auto' takes it from `phalanx up`, 'now' this clock; env PHALANX_EPOCH
    #[arg(long)]
    pub epoch: Option<String>,
    /// wait for these liveliness tokens (role/id, comma-separated) before the first message; env PHALANX_AWAIT_FOR
    #[arg(long = "await", value_name = "ROLE/ID[,..]")]
    pub await_for: Option<String>,
    /// lockstep: a missing input counts as dropped after this long, s (default: 5.0); env PHALANX_TICK_TIMEOUT
    #[arg(long)]
    pub tick_timeout: Option<String>,
    /// fall back to the raw sensor after this long without y^c, s (default: 1 in realtime, 5 in lockstep); env PHALANX_SENSOR_TIMEOUT
    #[arg(long)]
    pub sensor_timeout: Option<String>,
    /// wait this long for the other processes at start, s (default: 120.0); env PHALANX_START_TIMEOUT
    #[arg(long)]
    pub start_timeout: Option<String>,
    /// netem's seed (accepted, unused by an agent); env PHALANX_SEED
    #[arg(long)]
    pub seed: Option<String>,
    /// Python's thread switch interval (accepted, unused here); env PHALANX_SWITCH_INTERVAL_S
    #[arg(long)]
    pub switch_interval_s: Option<String>,
    /// which follower of the scenario; env PHALANX_ID
    #[arg(long)]
    pub id: Option<String>,
    /// realtime: on a tick without a fresh y^c, hold the newest innovation (default); env PHALANX_HOLD_INNOVATION
    #[arg(long, overrides_with = "no_hold_innovation")]
    pub hold_innovation: bool,
    /// realtime: predict only on a tick without a fresh y^c
    #[arg(long, overrides_with = "hold_innovation")]
    pub no_hold_innovation: bool,
    /// realtime: how long a tick waits for its inputs, as a share of the period, 0..1 (default: 0.8); env PHALANX_INPUT_WAIT
    #[arg(long)]
    pub input_wait: Option<String>,
}

/// (setting name, its flag) of every setting; the environment variable is PHALANX_<NAME>.
const SETTINGS: [(&str, &str); 25] = [
    ("scenario", "SCENARIO"),
    ("zenoh_connect", "--connect"),
    ("zenoh_listen", "--listen"),
    ("zenoh_mode", "--zenoh-mode"),
    ("zenoh_config", "--zenoh-config"),
    ("secure", "--secure"),
    ("run", "--run"),
    ("config", "--config"),
    ("heartbeat", "--heartbeat"),
    ("mode", "--mode"),
    ("rate", "--rate"),
    ("duration", "--duration"),
    ("method", "--method"),
    ("sample", "--sample"),
    ("design", "--design"),
    ("epoch", "--epoch"),
    ("await_for", "--await"),
    ("tick_timeout", "--tick-timeout"),
    ("sensor_timeout", "--sensor-timeout"),
    ("start_timeout", "--start-timeout"),
    ("seed", "--seed"),
    ("switch_interval_s", "--switch-interval-s"),
    ("id", "--id"),
    ("hold_innovation", "--hold-innovation"),
    ("input_wait", "--input-wait"),
];

fn env_of(name: &str) -> String {
    format!("PHALANX_{}", name.to_uppercase())
}

fn flag_of(name: &str) -> &'static str {
    SETTINGS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, f)| *f)
        .expect("a known setting")
}

/// Python's repr of a float in messages (`-3.0`, `0.5`).
fn py_float(v: f64) -> String {
    if v.is_finite() && v.fract() == 0.0 && v.abs() < 1e16 {
        format!("{v:.1}")
    } else {
        format!("{v}")
    }
}

struct Resolver {
    cli: HashMap<&'static str, String>,
    env: HashMap<String, String>,
    config: HashMap<String, String>,
}

impl Resolver {
    fn err(&self, name: &str, msg: &str) -> String {
        if name == "scenario" {
            return format!("SCENARIO: {msg} (or env {})", env_of(name));
        }
        format!("{} {msg} (or env {})", flag_of(name), env_of(name))
    }

    fn raw(&self, name: &str) -> Option<String> {
        self.cli
            .get(name)
            .cloned()
            .or_else(|| self.env.get(&env_of(name)).cloned())
            .or_else(|| self.config.get(name).cloned())
    }

    fn given(&self, name: &str) -> bool {
        self.raw(name).is_some()
    }

    fn text(&self, name: &str, default: &str) -> String {
        self.raw(name).unwrap_or_else(|| default.to_owned())
    }

    fn float(&self, name: &str) -> Result<Option<f64>, String> {
        match self.raw(name) {
            None => Ok(None),
            Some(s) => match s.trim().parse::<f64>() {
                Ok(v) => Ok(Some(v)),
                Err(_) => Err(self.err(
                    name,
                    &format!("Input should be a valid number, unable to parse string as a number, got '{s}'"),
                )),
            },
        }
    }

    fn positive(&self, name: &str) -> Result<Option<f64>, String> {
        match self.float(name)? {
            Some(v) if !(v.is_finite() && v > 0.0) => Err(self.err(
                name,
                &format!("must be a positive number, got {}", py_float(v)),
            )),
            v => Ok(v),
        }
    }

    fn int(&self, name: &str) -> Result<Option<i64>, String> {
        match self.raw(name) {
            None => Ok(None),
            Some(s) => s.trim().parse::<i64>().map(Some).map_err(|_| {
                self.err(
                    name,
                    &format!("Input should be a valid integer, unable to parse string as an integer, got '{s}'"),
                )
            }),
        }
    }

    fn boolean(&self, name: &str, default: bool) -> Result<bool, String> {
        match self.raw(name) {
            None => Ok(default),
            Some(s) => match s.trim().to_lowercase().as_str() {
                "1" | "true" | "t" | "yes" | "y" | "on" => Ok(true),
                "0" | "false" | "f" | "no" | "n" | "off" => Ok(false),
                _ => Err(self.err(name, &format!("Input should be a valid boolean, got '{s}'"))),
            },
        }
    }

    fn choice(&self, name: &str, default: &str, choices: &[&str]) -> Result<String, String> {
        let v = self.text(name, default);
        if choices.contains(&v.as_str()) {
            return Ok(v);
        }
        let list: Vec<String> = choices.iter().map(|c| format!("'{c}'")).collect();
        Err(self.err(
            name,
            &format!("Input should be {}, got '{v}'", list.join(" or ")),
        ))
    }
}

/// The items of a comma-separated list.
fn items(s: &str) -> Vec<String> {
    s.split(',')
        .map(str::trim)
        .filter(|x| !x.is_empty())
        .map(String::from)
        .collect()
}

/// `wire._check_run`: a run id usable in a key expression.
pub fn check_run(run: &str) -> Result<(), String> {
    if run.is_empty() || run.chars().any(|c| "/*$?#".contains(c)) || run != run.trim() {
        return Err(format!(
            "run id '{run}' must be non-empty and contain none of / * $ ? # or spaces"
        ));
    }
    Ok(())
}

/// The `--config FILE`'s settings (YAML or JSON: setting names to values), as text.
fn config_file(path: &str) -> Result<HashMap<String, String>, String> {
    let text =
        std::fs::read_to_string(path).map_err(|e| format!("--config {path}: cannot read ({e})"))?;
    let json = path.to_lowercase().ends_with(".json");
    let data: serde_yaml::Value = if json {
        let v: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| format!("--config {path}: not valid JSON ({e})"))?;
        serde_yaml::to_value(v).map_err(|e| format!("--config {path}: {e}"))?
    } else {
        serde_yaml::from_str(&text).map_err(|e| format!("--config {path}: not valid YAML ({e})"))?
    };
    let map = match data {
        serde_yaml::Value::Null => return Ok(HashMap::new()),
        serde_yaml::Value::Mapping(m) => m,
        _ => {
            return Err(format!(
                "--config {path}: expected a mapping of setting names to values"
            ))
        }
    };
    let mut out = HashMap::new();
    for (k, v) in map {
        let key = match &k {
            serde_yaml::Value::String(s) => s.replace('-', "_"),
            other => serde_yaml::to_string(other)
                .unwrap_or_default()
                .trim()
                .to_owned(),
        };
        if !SETTINGS.iter().any(|(n, _)| *n == key) || key == "config" {
            let mut known: Vec<&str> = SETTINGS
                .iter()
                .map(|(n, _)| *n)
                .filter(|n| *n != "config")
                .collect();
            known.sort();
            return Err(format!(
                "--config {path}: unknown setting '{key}' (settings: {})",
                known.join(", ")
            ));
        }
        let text = match v {
            serde_yaml::Value::String(s) => s,
            serde_yaml::Value::Bool(b) => b.to_string(),
            serde_yaml::Value::Number(n) => n.to_string(),
            serde_yaml::Value::Sequence(items) => items
                .iter()
                .map(|x| match x {
                    serde_yaml::Value::String(s) => s.clone(),
                    o => serde_yaml::to_string(o)
                        .unwrap_or_default()
                        .trim()
                        .to_owned(),
                })
                .collect::<Vec<_>>()
                .join(","),
            serde_yaml::Value::Null => continue,
            other => serde_yaml::to_string(&other)
                .unwrap_or_default()
                .trim()
                .to_owned(),
        };
        out.insert(key, text);
    }
    Ok(out)
}

/// The settings of `cli` with `env` (the process environment) and the config file.
pub fn resolve(cli: Cli, env: &HashMap<String, String>) -> Result<Settings, String> {
    let mut given: HashMap<&'static str, String> = HashMap::new();
    let fields: [(&'static str, Option<String>); 24] = [
        ("scenario", cli.scenario),
        ("zenoh_connect", cli.zenoh_connect),
        ("zenoh_listen", cli.zenoh_listen),
        ("zenoh_mode", cli.zenoh_mode),
        ("zenoh_config", cli.zenoh_config),
        ("secure", cli.secure),
        ("run", cli.run),
        ("config", cli.config),
        ("heartbeat", cli.heartbeat),
        ("mode", cli.mode),
        ("rate", cli.rate),
        ("duration", cli.duration),
        ("method", cli.method),
        ("sample", cli.sample),
        ("design", cli.design),
        ("epoch", cli.epoch),
        ("await_for", cli.await_for),
        ("tick_timeout", cli.tick_timeout),
        ("sensor_timeout", cli.sensor_timeout),
        ("start_timeout", cli.start_timeout),
        ("seed", cli.seed),
        ("switch_interval_s", cli.switch_interval_s),
        ("id", cli.id),
        ("input_wait", cli.input_wait),
    ];
    for (name, v) in fields {
        if let Some(v) = v {
            given.insert(name, v);
        }
    }
    if cli.hold_innovation || cli.no_hold_innovation {
        given.insert("hold_innovation", cli.hold_innovation.to_string());
    }
    let config_path = given
        .get("config")
        .cloned()
        .or_else(|| env.get("PHALANX_CONFIG").cloned())
        .filter(|p| !p.is_empty());
    let config = match config_path {
        Some(p) => config_file(&p)?,
        None => HashMap::new(),
    };
    let r = Resolver {
        cli: given,
        env: env.clone(),
        config,
    };

    let scenario = r.raw("scenario").ok_or_else(|| {
        "SCENARIO is required (a preset name or the scenario's file; or env PHALANX_SCENARIO)"
            .to_owned()
    })?;
    let zenoh_mode = r.choice("zenoh_mode", "peer", &["peer", "client", "router"])?;
    let zenoh_config = match r.raw("zenoh_config") {
        None => None,
        Some(p) if p.is_empty() => None,
        Some(p) => {
            if !std::path::Path::new(&p).is_file() {
                return Err(r.err("zenoh_config", &format!("no such file: {p}")));
            }
            Some(PathBuf::from(p))
        }
    };
    let secure = match r.raw("secure") {
        None => None,
        Some(p) if p.is_empty() => None,
        Some(p) => {
            if !std::path::Path::new(&p).is_dir() {
                return Err(r.err(
                    "secure",
                    &format!("no such directory: {p} (make it with `phalanx certs {p}`)"),
                ));
            }
            Some(PathBuf::from(p))
        }
    };
    let run = r.text("run", "default");
    check_run(&run).map_err(|e| r.err("run", &e))?;
    let mode = match r
        .choice("mode", "lockstep", &["lockstep", "realtime"])?
        .as_str()
    {
        "realtime" => Mode::Realtime,
        _ => Mode::Lockstep,
    };
    let rate = match r.raw("rate") {
        None => Rate::Default,
        Some(s) if s.trim().eq_ignore_ascii_case("auto") => Rate::Auto,
        Some(s) => match s.trim().parse::<f64>() {
            Ok(v) if v.is_finite() && v > 0.0 => Rate::Hz(v),
            Ok(v) => {
                return Err(r.err(
                    "rate",
                    &format!("must be a positive number, got {}", py_float(v)),
                ))
            }
            Err(_) => {
                return Err(r.err(
                    "rate",
                    &format!("must be a positive number of Hz or 'auto', got '{s}'"),
                ))
            }
        },
    };
    let epoch = match r.text("epoch", "auto").as_str() {
        "auto" | "" => Epoch::Auto,
        "now" => Epoch::Now,
        s => Epoch::At(s.parse::<f64>().map_err(|_| {
            r.err(
                "epoch",
                &format!("must be unix seconds, 'now' or 'auto', got '{s}'"),
            )
        })?),
    };
    let await_for = items(&r.text("await_for", ""))
        .into_iter()
        .map(|item| match item.split_once('/') {
            Some((role, id)) => (
                role.to_owned(),
                if id.is_empty() { "0" } else { id }.to_owned(),
            ),
            None => (item, "0".to_owned()),
        })
        .collect();
    let id = r.int("id")?.ok_or_else(|| r.err("id", "is required"))?;
    r.int("seed")?;
    r.positive("switch_interval_s")?;
    let input_wait = r.float("input_wait")?.unwrap_or(0.8);
    if input_wait.is_nan() || input_wait <= 0.0 {
        return Err(r.err("input_wait", "Input should be greater than 0"));
    }
    if input_wait >= 1.0 {
        return Err(r.err("input_wait", "Input should be less than 1"));
    }
    let path = |name: &str| r.raw(name).filter(|p| !p.is_empty()).map(PathBuf::from);
    Ok(Settings {
        scenario,
        connect: items(&r.text("zenoh_connect", "")),
        listen: items(&r.text("zenoh_listen", "")),
        zenoh_mode_given: r.given("zenoh_mode"),
        zenoh_mode,
        zenoh_config,
        secure,
        run,
        heartbeat: path("heartbeat"),
        mode,
        rate,
        duration: r.positive("duration")?,
        method: r.raw("method").filter(|m| !m.is_empty()),
        sample: r.positive("sample")?,
        design: path("design"),
        epoch,
        await_for,
        tick_timeout: r.positive("tick_timeout")?.unwrap_or(5.0),
        sensor_timeout: r.positive("sensor_timeout")?,
        start_timeout: r.positive("start_timeout")?.unwrap_or(120.0),
        id,
        hold_innovation: r.boolean("hold_innovation", true)?,
        input_wait,
    })
}

/// Parse the command line and the environment; `Err((text, exit code))` for help (0) or an
/// error (2: one line).
pub fn from_args<I: IntoIterator<Item = String>>(
    args: I,
    env: &HashMap<String, String>,
) -> Result<Settings, (String, i32)> {
    let cli = match Cli::try_parse_from(args) {
        Ok(c) => c,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
                return Err((e.render().to_string(), 0));
            }
            let text = e.render().to_string();
            let first = text
                .lines()
                .find(|l| !l.trim().is_empty())
                .unwrap_or("bad command line")
                .trim()
                .trim_start_matches("error: ")
                .to_owned();
            let first = match e.kind() {
                ErrorKind::UnknownArgument => {
                    let arg = e
                        .get(clap::error::ContextKind::InvalidArg)
                        .map(|v| v.to_string())
                        .unwrap_or_default();
                    if arg.is_empty() {
                        first
                    } else {
                        format!("unrecognized arguments: {arg}")
                    }
                }
                _ => first,
            };
            return Err((first, 2));
        }
    };
    resolve(cli, env).map_err(|e| (e, 2))
}

/// The process's environment as a map (tests pass their own).
pub fn process_env() -> HashMap<String, String> {
    std::env::vars().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str], env: &[(&str, &str)]) -> Result<Settings, (String, i32)> {
        let env: HashMap<String, String> = env
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        from_args(
            std::iter::once("phalanx-agent".to_owned()).chain(args.iter().map(|s| s.to_string())),
            &env,
        )
    }

    #[test]
    fn the_python_agents_command_line() {
        // what `phalanx up` gives an agent (settings.argv of AgentSettings)
        let s = parse(
            &[
                "paper-case1",
                "--connect",
                "tcp/127.0.0.1:7447",
                "--listen",
                "tcp/127.0.0.1:0",
                "--run",
                "r1",
                "--mode",
                "realtime",
                "--rate",
                "auto",
                "--duration",
                "20.0",
                "--design",
                "/tmp/d.json",
                "--await",
                "recorder/0",
                "--id",
                "3",
                "--seed",
                "7",
                "--switch-interval-s",
                "0.0002",
            ],
            &[],
        )
        .unwrap();
        assert_eq!(s.scenario, "paper-case1");
        assert_eq!(s.connect, vec!["tcp/127.0.0.1:7447"]);
        assert_eq!((s.run.as_str(), s.id, s.mode), ("r1", 3, Mode::Realtime));
        assert_eq!((s.rate, s.duration), (Rate::Auto, Some(20.0)));
        assert!(s.probing());
        assert_eq!(s.await_for, vec![("recorder".to_owned(), "0".to_owned())]);
        assert_eq!(s.design, Some(PathBuf::from("/tmp/d.json")));
        assert_eq!(
            (
                s.tick_timeout,
                s.sensor_timeout,
                s.start_timeout,
                s.input_wait
            ),
            (5.0, None, 120.0, 0.8)
        );
        assert!(s.hold_innovation && s.epoch == Epoch::Auto && !s.zenoh_mode_given);
        let s = parse(
            &[
                "x",
                "--id=2",
                "--no-hold-innovation",
                "--rate",
                "250",
                "--epoch",
                "now",
            ],
            &[],
        )
        .unwrap();
        assert_eq!(
            (s.rate, s.epoch, s.hold_innovation),
            (Rate::Hz(250.0), Epoch::Now, false)
        );
    }

    #[test]
    fn environment_and_precedence() {
        let env = [
            ("PHALANX_ID", "4"),
            ("PHALANX_RUN", "fromenv"),
            ("PHALANX_MODE", "realtime"),
            ("PHALANX_ZENOH_CONNECT", "tcp/127.0.0.1:1,tcp/127.0.0.1:2"),
            ("PHALANX_HOLD_INNOVATION", "false"),
            ("PHALANX_DESIGN", "/tmp/x.json"),
            ("PHALANX_SCENARIO", "paper-case2"),
        ];
        let s = parse(&[], &env).unwrap();
        assert_eq!(
            (s.id, s.run.as_str(), s.mode),
            (4, "fromenv", Mode::Realtime)
        );
        assert_eq!(s.connect.len(), 2);
        assert!(!s.hold_innovation);
        assert_eq!(s.scenario, "paper-case2");
        let s = parse(&["paper-case1", "--run", "flag", "--hold-innovation"], &env).unwrap();
        assert_eq!(
            (s.run.as_str(), s.scenario.as_str()),
            ("flag", "paper-case1"),
            "flags win"
        );
        assert!(s.hold_innovation);
        // the config file is below the environment
        let dir = crate::scratch::Scratch::new("cfg");
        let f = dir.file(
            "c.yaml",
            "run: fromfile\nid: 5\ninput-wait: 0.5\nzenoh_connect: [tcp/a:1, tcp/b:2]\n",
        );
        let s = parse(
            &["sc", "--config", f.to_str().unwrap()],
            &[("PHALANX_RUN", "env")],
        )
        .unwrap();
        assert_eq!((s.run.as_str(), s.id, s.input_wait), ("env", 5, 0.5));
        assert_eq!(s.connect, vec!["tcp/a:1", "tcp/b:2"]);
        std::fs::write(&f, "bogus: 1\n").unwrap();
        let (e, rc) =
            parse(&["sc", "--id", "1", "--config", f.to_str().unwrap()], &[]).unwrap_err();
        assert!(
            e.contains("unknown setting 'bogus' (settings: ") && rc == 2,
            "{e}"
        );
    }

    #[test]
    fn bad_command_lines_are_one_line_exit_2() {
        let cases: [(&[&str], &str); 9] = [
            (
                &["sc", "--id", "1", "--bogus"],
                "unrecognized arguments: --bogus",
            ),
            (&["sc"], "--id is required (or env PHALANX_ID)"),
            (&["sc", "--id", "x"], "--id Input should be a valid integer"),
            (
                &["sc", "--id", "1", "--rate", "-3"],
                "--rate must be a positive number, got -3.0 (or env PHALANX_RATE)",
            ),
            (
                &["sc", "--id", "1", "--rate", "fast"],
                "--rate must be a positive number of Hz or 'auto', got 'fast'",
            ),
            (
                &["sc", "--id", "1", "--mode", "fast"],
                "--mode Input should be 'lockstep' or 'realtime', got 'fast'",
            ),
            (
                &["sc", "--id", "1", "--run", "a/b"],
                "--run run id 'a/b' must be non-empty and contain none of",
            ),
            (
                &["sc", "--id", "1", "--input-wait", "1.5"],
                "--input-wait Input should be less than 1",
            ),
            (
                &["sc", "--id", "1", "--epoch", "soon"],
                "--epoch must be unix seconds, 'now' or 'auto', got 'soon'",
            ),
        ];
        for (args, want) in cases {
            let (e, rc) = parse(args, &[]).unwrap_err();
            assert_eq!(rc, 2, "{args:?}");
            assert!(e.starts_with(want), "{args:?}: {e}");
            assert_eq!(e.lines().count(), 1, "{args:?}: one line: {e}");
        }
        let (e, rc) = parse(&["sc", "--id", "1", "--duration", "0"], &[]).unwrap_err();
        assert_eq!(
            (e.as_str(), rc),
            (
                "--duration must be a positive number, got 0.0 (or env PHALANX_DURATION)",
                2
            )
        );
        let (help, rc) = parse(&["--help"], &[]).unwrap_err();
        assert_eq!(rc, 0);
        assert!(
            help.contains("PHALANX_ZENOH_CONNECT") && help.contains("--input-wait"),
            "{help}"
        );
    }

    #[test]
    fn abbreviations_as_argparse() {
        let s = parse(&["sc", "--id", "1", "--dur", "2"], &[]).unwrap();
        assert_eq!(s.duration, Some(2.0));
    }
}
