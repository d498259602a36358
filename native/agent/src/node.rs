//! The agent's edge to the world, as `phalanx/shell/node.py`: the Zenoh config (Phalanx's
//! defaults < `--zenoh-config` < the flags), one inbox fed by every subscription on Zenoh's
//! receive thread (newest-per-key reads of a backlog), who is alive (liveliness tokens), counted
//! publishers (the last word `published/agent/<i>` carries the counts), the drop log (counted,
//! logged at most once a second per key).

use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicI64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};
use zenoh::{Config, Session, Wait};

use crate::clock;
use crate::settings::Settings;
use crate::wire::{self, count, Counters};

/// Phalanx's Zenoh defaults, applied where neither `--zenoh-config` nor a flag says otherwise.
const ZENOH_DEFAULTS: [(&str, &str); 4] = [
    ("scouting/multicast/enabled", "false"), // it joins whatever Zenoh is on the LAN
    ("scouting/gossip/enabled", "true"),     // peers that listen build a mesh from one seed
    ("open/return_conditions/declares", "false"), // else a random 500 ms open in peer mode
    ("transport/link/tx/lease", "5000"), // a hung peer is noticed in ~5 s (as phalanx/shell/node.py)
];

pub fn log(who: &str, msg: &str) {
    eprintln!("[{who}] {msg}");
}

fn leaves(v: &serde_json::Value, prefix: &str, out: &mut Vec<String>) {
    match v {
        serde_json::Value::Object(m) if !m.is_empty() => {
            for (k, x) in m {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}/{k}")
                };
                leaves(x, &p, out);
            }
        }
        _ => out.push(prefix.to_owned()),
    }
}

/// Zenoh's message without the Rust source location.
fn zerr(e: impl std::fmt::Display) -> String {
    e.to_string()
        .split(" at /")
        .next()
        .unwrap_or("")
        .trim()
        .to_owned()
}

/// The session's config: Phalanx defaults < the `--zenoh-config` file < the flags (mode,
/// connect, listen) < `--secure` (mutual TLS as `agent-<id>`).
pub fn zenoh_config(s: &Settings) -> Result<Config, String> {
    let mut user: Vec<String> = Vec::new();
    let mut cfg = match &s.zenoh_config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| format!("--zenoh-config {}: {e}", path.display()))?;
            let v: serde_json::Value = json5::from_str(&text)
                .map_err(|e| format!("--zenoh-config {}: {e}", path.display()))?;
            leaves(&v, "", &mut user);
            Config::from_file(path)
                .map_err(|e| format!("--zenoh-config {}: {}", path.display(), zerr(e)))?
        }
        None => Config::default(),
    };
    let user_sets = |key: &str| {
        user.iter().any(|u| {
            u == key || u.starts_with(&format!("{key}/")) || key.starts_with(&format!("{u}/"))
        })
    };
    let put = |cfg: &mut Config, key: &str, value: String, what: &str| {
        cfg.insert_json5(key, &value)
            .map_err(|e| format!("{what}: {}", zerr(e)))
    };
    for (key, value) in ZENOH_DEFAULTS {
        if !user_sets(key) {
            put(&mut cfg, key, value.to_owned(), key)?;
        }
    }
    if s.zenoh_mode_given || !user_sets("mode") {
        put(
            &mut cfg,
            "mode",
            format!("\"{}\"", s.zenoh_mode),
            "--zenoh-mode",
        )?;
    }
    let json = |v: &[String]| serde_json::to_string(v).expect("strings serialise");
    if !s.connect.is_empty() {
        put(&mut cfg, "connect/endpoints", json(&s.connect), "--connect")?;
    }
    let proto = if s.secure.is_some() { "tls" } else { "tcp" };
    let mut listen = s.listen.clone();
    if listen.is_empty()
        && !s.connect.is_empty()
        && s.zenoh_mode != "client"
        && !user_sets("listen")
    {
        listen = vec![format!("{proto}/127.0.0.1:0")]; // so that peers connecting to us find us (gossip)
    }
    if !listen.is_empty() && s.zenoh_mode != "client" {
        put(&mut cfg, "listen/endpoints", json(&listen), "--listen")?;
    }
    if let Some(dir) = &s.secure {
        if listen.is_empty() && !user_sets("listen") {
            let l = if s.zenoh_mode == "client" {
                "[]"
            } else {
                r#"["tls/127.0.0.1:0"]"#
            };
            put(&mut cfg, "listen/endpoints", l.to_owned(), "--secure")?;
        }
        secure(&mut cfg, dir, s)?;
    }
    Ok(cfg)
}

/// `--secure DIR` (`phalanx/shell/secure.py` `zenoh_pieces`): TLS links only, this identity's
/// certificate on both sides of every link, the swarm's CA. The access-control policy is the
/// other processes' to apply (each filters its own links); this one does not duplicate acl.py.
fn secure(cfg: &mut Config, dir: &Path, s: &Settings) -> Result<(), String> {
    if !cfg!(feature = "tls") {
        return Err(format!(
            "--secure {}: this phalanx-agent was built without TLS (cargo build --release --features tls)",
            dir.display()
        ));
    }
    let who = format!("agent-{}", s.id);
    let ids = std::fs::read_to_string(dir.join("identities.json")).map_err(|e| {
        format!(
            "--secure {}: cannot read identities.json ({e})",
            dir.display()
        )
    })?;
    if !ids.contains(&format!("\"{who}\"")) {
        return Err(format!(
            "--secure {}: no identity '{who}' in it (make it with `phalanx certs`)",
            dir.display()
        ));
    }
    for ep in s.connect.iter().chain(&s.listen) {
        if !ep.starts_with("tls/") {
            return Err(format!(
                "--secure: endpoint {ep} is not TLS (every --connect/--listen endpoint must be tls/...)"
            ));
        }
    }
    let path = |name: &str| -> Result<String, String> {
        let p = dir.join(name);
        if !p.is_file() {
            return Err(format!("--secure {}: {name} is missing", dir.display()));
        }
        Ok(serde_json::to_string(&p.to_string_lossy()).expect("a string serialises"))
    };
    let (ca, cert, key) = (
        path("ca.pem")?,
        path(&format!("{who}.pem"))?,
        path(&format!("{who}.key"))?,
    );
    let pieces: [(&str, String); 9] = [
        ("transport/link/protocols", r#"["tls"]"#.to_owned()),
        ("transport/link/tls/root_ca_certificate", ca),
        ("transport/link/tls/listen_certificate", cert.clone()),
        ("transport/link/tls/listen_private_key", key.clone()),
        ("transport/link/tls/connect_certificate", cert),
        ("transport/link/tls/connect_private_key", key),
        ("transport/link/tls/enable_mtls", "true".to_owned()),
        (
            "transport/link/tls/verify_name_on_connect",
            "false".to_owned(),
        ),
        (
            "transport/link/tls/close_link_on_expiration",
            "true".to_owned(),
        ),
    ];
    for (k, v) in pieces {
        cfg.insert_json5(k, &v)
            .map_err(|e| format!("--secure: {k}: {}", zerr(e)))?;
    }
    Ok(())
}

// ---- the inbox ---------------------------------------------------------------------------

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tag {
    Measured,
    Delivery,
}

/// A received message: (tag, key, payload, receive time in unix ns).
#[derive(Clone, Debug)]
pub struct Item {
    pub tag: Tag,
    pub key: String,
    pub payload: Vec<u8>,
    pub recv_ns: u64,
}

/// When a waiting loop is worth waking: the receive callback notes the newest tick of each input
/// kind and wakes the loop waiting for tick k only once both kinds have reached k (a realtime
/// tick then costs one wake-up for its two inputs instead of one per message). A hint only: the
/// loop still validates every message and decides with the policy, in arrival order.
pub struct Gate {
    /// the tick the loop waits for, -1 when it does not wait
    waiting: AtomicI64,
    newest_m: AtomicI64,
    newest_d: AtomicI64,
    thread: std::thread::Thread,
}

impl Gate {
    fn new() -> Gate {
        Gate {
            waiting: AtomicI64::new(-1),
            newest_m: AtomicI64::new(-1),
            newest_d: AtomicI64::new(-1),
            thread: std::thread::current(),
        }
    }

    /// On the receive thread, before the item is queued: the newest tick of its kind.
    fn note(&self, tag: Tag, payload: &[u8]) {
        #[derive(serde::Deserialize)]
        struct Tick {
            tick: i64,
        }
        let Ok(Tick { tick }) = serde_json::from_slice::<Tick>(payload) else {
            return; // the loop drops it (and counts it) when it reads it
        };
        let newest = match tag {
            Tag::Measured => &self.newest_m,
            Tag::Delivery => &self.newest_d,
        };
        newest.fetch_max(tick, Ordering::SeqCst);
    }

    /// On the receive thread, after the item is queued: wake the loop when both inputs of the
    /// tick it waits for may be in.
    fn wake_if_complete(&self) {
        let k = self.waiting.load(Ordering::SeqCst);
        let both = self
            .newest_m
            .load(Ordering::SeqCst)
            .min(self.newest_d.load(Ordering::SeqCst));
        if k >= 0 && both >= k {
            self.thread.unpark();
        }
    }

    /// The loop waits for tick k's inputs (`None`: no longer).
    pub fn wait_for(&self, k: Option<i64>) {
        self.waiting.store(k.unwrap_or(-1), Ordering::SeqCst);
    }
}

/// Every subscription of a run feeds one channel from Zenoh's receive thread (the callback only
/// sends); the loop takes one item waiting, or the newest per key of all there are.
pub struct Inbox {
    rx: mpsc::Receiver<Item>,
    pending: VecDeque<Item>,
    pub superseded: u64,
}

impl Inbox {
    /// One item, waiting at most `timeout_s` (0: only what is there).
    pub fn get(&mut self, timeout_s: f64) -> Option<Item> {
        if let Some(it) = self.pending.pop_front() {
            return Some(it);
        }
        if timeout_s <= 0.0 {
            return self.rx.try_recv().ok();
        }
        self.rx
            .recv_timeout(Duration::from_secs_f64(timeout_s))
            .ok()
    }

    pub fn drain(&mut self) -> Vec<Item> {
        let mut out: Vec<Item> = self.pending.drain(..).collect();
        while let Ok(it) = self.rx.try_recv() {
            out.push(it);
        }
        out
    }

    /// The newest item per key of everything queued (in arrival order); the older ones are
    /// dropped unread and counted in `superseded`.
    pub fn newest(&mut self) -> Vec<Item> {
        let items = self.drain();
        if items.len() <= 1 {
            return items;
        }
        let n = items.len();
        let mut last: HashMap<String, Item> = HashMap::new();
        for it in items {
            last.insert(it.key.clone(), it);
        }
        self.superseded += (n - last.len()) as u64;
        let mut out: Vec<Item> = last.into_values().collect();
        out.sort_by_key(|it| it.recv_ns);
        out
    }

    pub fn put_back(&mut self, items: Vec<Item>) {
        self.pending.extend(items);
    }
}

/// Who is alive in a run, from the liveliness tokens `alive/<role>/<id>`.
#[derive(Clone, Default)]
pub struct Alive(Arc<Mutex<HashSet<(String, String)>>>);

impl Alive {
    pub fn is_alive(&self, role: &str, id: &str) -> bool {
        self.0
            .lock()
            .map(|s| s.contains(&(role.to_owned(), id.to_owned())))
            .unwrap_or(false)
    }
}

/// Counts and logs dropped messages: at most one line per second per key.
pub struct DropLog {
    who: String,
    last: HashMap<String, Instant>,
    suppressed: HashMap<String, u64>,
}

impl DropLog {
    pub fn drop_msg(&mut self, c: &mut Counters, key: &str, reason: &str) {
        count(c, "dropped_bad");
        let now = Instant::now();
        if let Some(t) = self.last.get(key) {
            if now.duration_since(*t) < Duration::from_secs(1) {
                *self.suppressed.entry(key.to_owned()).or_insert(0) += 1;
                return;
            }
        }
        self.last.insert(key.to_owned(), now);
        let more = self.suppressed.remove(key).unwrap_or(0);
        let tail = if more > 0 {
            format!(" (+{more} more since last report)")
        } else {
            String::new()
        };
        let reason: String = reason.chars().take(200).collect();
        log(
            &self.who,
            &format!("dropped a message on {key}: {reason}{tail}"),
        );
    }
}

/// A publisher that counts its puts (a recording is checked against the counts).
pub struct Counted {
    publisher: Publisher<'static>,
    key: String,
}

/// One run on the process's session (the run itself, or its `--rate auto` probe, which has its
/// own inbox, liveliness, counters and publishers): dropping it undeclares them.
pub struct Node {
    pub session: Session,
    pub run: String,
    pub who: String,
    pub id: i64,
    pub inbox: Inbox,
    pub alive: Alive,
    pub counters: Counters,
    pub drops: DropLog,
    pub published: BTreeMap<String, u64>,
    tx: mpsc::Sender<Item>,
    pub gate: Arc<Gate>,
    subs: Vec<Subscriber<()>>,
    _live: Subscriber<()>,
    token: Option<LivelinessToken>,
    status_pub: Option<Counted>,
    last_status: Option<Instant>,
}

impl Node {
    pub fn new(session: &Session, run: &str, id: i64) -> Result<Node, String> {
        let (tx, rx) = mpsc::channel();
        let alive = Alive::default();
        let set = alive.0.clone();
        let prefix_len = wire::key(run, &["alive"]).split('/').count();
        let live = session
            .liveliness()
            .declare_subscriber(wire::key(run, &["alive", "**"]))
            .history(true)
            .callback(move |smp: Sample| {
                let parts: Vec<&str> = smp.key_expr().as_str().split('/').collect();
                if parts.len() < prefix_len + 2 {
                    return;
                }
                let who = (
                    parts[prefix_len].to_owned(),
                    parts[prefix_len + 1].to_owned(),
                );
                if let Ok(mut s) = set.lock() {
                    if smp.kind() == SampleKind::Put {
                        s.insert(who);
                    } else {
                        s.remove(&who);
                    }
                }
            })
            .wait()
            .map_err(zerr)?;
        let who = format!("agent {id}");
        Ok(Node {
            session: session.clone(),
            run: run.to_owned(),
            who: who.clone(),
            id,
            inbox: Inbox {
                rx,
                pending: VecDeque::new(),
                superseded: 0,
            },
            alive,
            counters: Counters::new(),
            drops: DropLog {
                who,
                last: HashMap::new(),
                suppressed: HashMap::new(),
            },
            published: BTreeMap::new(),
            tx,
            gate: Arc::new(Gate::new()),
            subs: Vec::new(),
            _live: live,
            token: None,
            status_pub: None,
            last_status: None,
        })
    }

    pub fn key(&self, parts: &[&str]) -> String {
        wire::key(&self.run, parts)
    }

    /// Subscribe `key` into the inbox with `tag` (a callback on Zenoh's receive thread).
    pub fn subscribe(&mut self, key: String, tag: Tag) -> Result<(), String> {
        let tx = self.tx.clone();
        let gate = self.gate.clone();
        let sub = self
            .session
            .declare_subscriber(key)
            .callback(move |smp: Sample| {
                let payload = smp.payload().to_bytes().into_owned();
                // the tick is noted before the item is queued and the waiting loop looked at
                // after: a loop that starts waiting meanwhile finds the item in the queue
                gate.note(tag, &payload);
                let item = Item {
                    tag,
                    key: smp.key_expr().as_str().to_owned(),
                    payload,
                    recv_ns: clock::now_ns(),
                };
                if tx.send(item).is_ok() {
                    gate.wake_if_complete();
                }
            })
            .wait()
            .map_err(zerr)?;
        self.subs.push(sub);
        Ok(())
    }

    pub fn publisher(&self, key: String) -> Result<Counted, String> {
        let publisher = self
            .session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zerr)?;
        Ok(Counted { publisher, key })
    }

    pub fn put(&mut self, p: &Counted, payload: Vec<u8>) {
        *self.published.entry(p.key.clone()).or_insert(0) += 1;
        if let Err(e) = p.publisher.put(payload).wait() {
            log(&self.who, &format!("put on {}: {}", p.key, zerr(e)));
        }
    }

    /// Declare the liveliness token (the subscriptions exist: a peer that sees it has seen
    /// them); then wait for the `--await` processes, at most `start_timeout_s`.
    pub fn ready(
        &mut self,
        awaited: &[(String, String)],
        start_timeout_s: f64,
        stop: &AtomicBool,
    ) -> Result<(), String> {
        let token = self
            .session
            .liveliness()
            .declare_token(self.key(&["alive", "agent", &self.id.to_string()]))
            .wait()
            .map_err(zerr)?;
        self.token = Some(token);
        if awaited.is_empty() {
            return Ok(());
        }
        let end = Instant::now() + Duration::from_secs_f64(start_timeout_s);
        loop {
            let missing: Vec<String> = awaited
                .iter()
                .filter(|(r, i)| !self.alive.is_alive(r, i))
                .map(|(r, i)| format!("{r}/{i}"))
                .collect();
            if missing.is_empty() || stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            if Instant::now() >= end {
                log(
                    &self.who,
                    &format!(
                        "starting without {} (not alive after {} s)",
                        missing.join(", "),
                        start_timeout_s
                    ),
                );
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Whether a status is due: once a second, or at once when `force` or `flipped` (the
    /// overrun state changed). Marks it sent.
    pub fn status_due(&mut self, force: bool, flipped: bool) -> bool {
        let now = Instant::now();
        let due = self
            .last_status
            .is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1));
        if !(force || flipped || due) {
            return false;
        }
        self.last_status = Some(now);
        true
    }

    /// `status/agent/<i>` with the counters, `stats` and the protocol version.
    pub fn send_status(&mut self, tick: u64, t: f64, stats: &BTreeMap<String, f64>) {
        if self.status_pub.is_none() {
            let key = self.key(&["status", "agent", &self.id.to_string()]);
            match self.publisher(key) {
                Ok(p) => self.status_pub = Some(p),
                Err(e) => {
                    log(&self.who, &format!("cannot publish its status: {e}"));
                    return;
                }
            }
        }
        let payload = wire::encode(&wire::Status {
            kind: "status",
            role: "agent",
            ident: self.id,
            tick,
            t,
            counters: &self.counters,
            stats,
            protocol: wire::PROTOCOL_VERSION,
        });
        let p = self.status_pub.take().expect("declared above");
        self.put(&p, payload);
        self.status_pub = Some(p);
    }

    /// The last word: per-key put counts on `published/agent/<i>`, this message included.
    pub fn publish_counts(&mut self) {
        let key = self.key(&["published", "agent", &self.id.to_string()]);
        let mut counts = self.published.clone();
        *counts.entry(key.clone()).or_insert(0) += 1;
        let payload = wire::encode(&wire::Published {
            kind: "published",
            role: "agent",
            ident: self.id,
            counts: &counts,
        });
        if let Err(e) = self
            .session
            .put(key, payload)
            .congestion_control(CongestionControl::Block)
            .wait()
        {
            log(
                &self.who,
                &format!("cannot say what it published: {}", zerr(e)),
            );
        }
    }
}

impl Drop for Node {
    fn drop(&mut self) {
        if let Some(t) = self.token.take() {
            let _ = t.undeclare().wait();
        }
        for s in self.subs.drain(..) {
            let _ = s.undeclare().wait();
        }
    }
}

/// Touch `path` every second from a thread of its own (docker HEALTHCHECK).
pub fn heartbeat(path: &Path) {
    let path = path.to_owned();
    if let Some(dir) = path.parent() {
        let _ = std::fs::create_dir_all(dir);
    }
    std::thread::spawn(move || loop {
        let _ = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .and_then(|f| f.set_modified(std::time::SystemTime::now()));
        std::thread::sleep(Duration::from_secs(1));
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(args: &[&str]) -> Settings {
        let env = HashMap::new();
        crate::settings::from_args(
            ["phalanx-agent", "sc", "--id", "3"]
                .iter()
                .chain(args)
                .map(|s| s.to_string()),
            &env,
        )
        .unwrap()
    }

    fn get(c: &Config, key: &str) -> String {
        c.get_json(key).unwrap()
    }

    #[test]
    fn phalanx_defaults_then_the_flags() {
        let c = zenoh_config(&settings(&["--connect", "tcp/127.0.0.1:7447"])).unwrap();
        assert_eq!(get(&c, "scouting/multicast/enabled"), "false");
        assert_eq!(get(&c, "open/return_conditions/declares"), "false");
        assert_eq!(get(&c, "transport/link/tx/lease"), "5000");
        assert_eq!(get(&c, "mode"), "\"peer\"");
        assert_eq!(get(&c, "connect/endpoints"), r#"["tcp/127.0.0.1:7447"]"#);
        assert_eq!(
            get(&c, "listen/endpoints"),
            r#"["tcp/127.0.0.1:0"]"#,
            "listens so peers find it"
        );
        let c = zenoh_config(&settings(&[
            "--connect",
            "tcp/127.0.0.1:7447",
            "--zenoh-mode",
            "client",
        ]))
        .unwrap();
        assert_eq!(get(&c, "mode"), "\"client\"");
        assert!(
            !get(&c, "listen/endpoints").contains("127.0.0.1:0"),
            "a client is not told to listen"
        );
    }

    #[test]
    fn the_zenoh_config_file_is_below_the_flags() {
        let dir = crate::scratch::Scratch::new("zc");
        let f = dir.file(
            "z.json5",
            "{ mode: 'client', transport: { link: { tx: { lease: 3000 } } } }",
        );
        let c = zenoh_config(&settings(&["--zenoh-config", f.to_str().unwrap()])).unwrap();
        assert_eq!(
            get(&c, "mode"),
            "\"client\"",
            "the file's mode: --zenoh-mode not given"
        );
        assert_eq!(
            get(&c, "transport/link/tx/lease"),
            "3000",
            "the file's, not Phalanx's default"
        );
        let c = zenoh_config(&settings(&[
            "--zenoh-config",
            f.to_str().unwrap(),
            "--zenoh-mode",
            "peer",
        ]))
        .unwrap();
        assert_eq!(get(&c, "mode"), "\"peer\"");
    }

    #[test]
    fn an_inbox_reads_the_newest_per_key() {
        let (tx, rx) = mpsc::channel();
        let mut ib = Inbox {
            rx,
            pending: VecDeque::new(),
            superseded: 0,
        };
        for (n, key) in ["m", "d", "m", "m", "d"].iter().enumerate() {
            tx.send(Item {
                tag: Tag::Measured,
                key: key.to_string(),
                payload: vec![n as u8],
                recv_ns: n as u64,
            })
            .unwrap();
        }
        let got: Vec<(String, u8)> = ib
            .newest()
            .into_iter()
            .map(|i| (i.key, i.payload[0]))
            .collect();
        assert_eq!(got, vec![("m".to_owned(), 3), ("d".to_owned(), 4)]);
        assert_eq!(ib.superseded, 3);
        assert!(ib.get(0.0).is_none());
    }
}
