//! Network faults between `fil` and an S3 server (issue 30, item 3). A proxy in front of the moto
//! server ([`FaultProxy`]) gives, for a seeded 5 % of requests, one of: a reset in the middle of
//! the request (half its body read); a reset after the server has done it (the reply lost); a
//! stall past the client's timeout (the server has done it, the reply never comes); a 500 or a
//! 503 of its own (S3's `InternalError`, `SlowDown`); or, after a good reply, the connection
//! closed without notice (an idle pooled connection closed by the server). Through it run:
//!
//! - the online pipeline's three robots (rgb, semantic, depth; `pipelines/online.toml`, q = 1) for
//!   four rounds, each round's `fil robot` runs then `fil cloud serve --once --min-uploads 3`, and
//!   every robot's `fil transfer --guide exchange+...` of the last generation: the real binary,
//!   beside the same run through the proxy without faults;
//! - the 100-robot fleet of `tests/integration/fleet.rs` ([`common::fleet`]: robots from four threads, two
//!   cloud workers, through `fil-steps`) in a child process: this test binary started again, its
//!   `AWS_ENDPOINT` on the proxy (fil-steps opens exchanges from the process's variables).
//!
//! Every upload is there once with one ack, accepted, naming its manifest; the generations are
//! 1..=N without a gap. The three robots' manifests, acks, guides and transferred models equal the
//! fault-free run's byte for byte; the fleet's last generation (which fuses every robot's latest
//! upload) is rebuilt byte for byte by a fault-free `fil cloud replay` (its two workers race, so
//! another fleet run numbers its generations otherwise, and a guide's model id carries the number).
//! A non-zero exit (or a step's error) must name the exchange's URL and a cause; it is counted and
//! run again once, as a pipeline's rerun would. The fault counts by kind, the requests (the extra
//! ones are the retries) and the wall times are printed (`--nocapture`); with `FIL_FAULTS_BASELINE`
//! set, a fault-free fleet runs too, for its wall time without faults (about 60 s more).
//!
//! The clients' request timeout is 2 s here (`AWS_TIMEOUT`; object_store's default is 30 s), so a
//! stall costs 2 s instead of 30. Needs an S3 server: `FIL_S3_URL` and `AWS_ENDPOINT`, as
//! `scripts/with_s3.sh` sets them; without them each test says so on stderr and passes, unless
//! `FIL_REQUIRE_S3` is set (CI), where it fails.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::{BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use crate::common::fleet::ROBOTS;
use crate::common::proxy::{self, Head, Proxy};
use crate::common::stores::{Cloud, Store};
use crate::common::{
    fil_env, generations, ok, read, record, record_cameras, render, render_unlabeled,
};
use crate::common::{scratch, TRAIN};
use fil_exchange::{Exchange, UploadId, Verdict};

/// Faulted requests, in basis points (5 %).
const FAULT_BP: u32 = 500;
const SEED: u64 = 30;
/// The clients' request timeout and the proxy's stall, longer than it.
const CLIENT_TIMEOUT: &str = "2s";
const STALL: Duration = Duration::from_millis(2500);
const SENSORS: [&str; 3] = ["rgb", "semantic", "depth"];
const ROUNDS: u64 = 4;
const GUIDE_LIMIT: u64 = 1 << 30;

/// The S3 store ([`Cloud::store`]) and its server's endpoint (`AWS_ENDPOINT`), or `None` with a
/// note; a panic where `FIL_REQUIRE_S3` is set.
fn s3() -> Option<(Store, String)> {
    let store = Cloud::S3.store()?;
    let Some(endpoint) = store.endpoint.clone() else {
        assert!(
            std::env::var_os("FIL_REQUIRE_S3").is_none(),
            "FIL_REQUIRE_S3 is set but AWS_ENDPOINT names no S3 server (run the tests under \
             scripts/with_s3.sh)"
        );
        eprintln!(
            "fault-injection test not run: AWS_ENDPOINT is not set (run it under \
             scripts/with_s3.sh)"
        );
        return None;
    };
    Some((store, endpoint))
}

// ---------------------------------------------------------------------------------------------
// The proxy.

/// What the proxy does to one request.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Fault {
    /// Half the request body read (all of a bodiless request), then a TCP reset.
    ResetMidRequest,
    /// The request forwarded and answered by the server, then a reset instead of the reply.
    ResetAfterServer,
    /// The request forwarded and answered, the reply held past the client's timeout, then closed.
    Stall,
    /// 500 InternalError from the proxy; the server never sees the request.
    Status500,
    /// 503 SlowDown from the proxy; the server never sees the request.
    Status503,
    /// The reply passed on, then the connection closed without `Connection: close`.
    IdleClose,
}

const KINDS: [Fault; 6] = [
    Fault::ResetMidRequest,
    Fault::ResetAfterServer,
    Fault::Stall,
    Fault::Status500,
    Fault::Status503,
    Fault::IdleClose,
];

impl Fault {
    fn name(self) -> &'static str {
        match self {
            Fault::ResetMidRequest => "reset mid-request",
            Fault::ResetAfterServer => "reset after the server",
            Fault::Stall => "stall",
            Fault::Status500 => "500",
            Fault::Status503 => "503",
            Fault::IdleClose => "idle close",
        }
    }
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[derive(Default)]
struct Counters {
    requests: AtomicU64,
    faults: [AtomicU64; 6],
    /// Requests that repeat a faulted one (same method and target): the clients' retries.
    retries: AtomicU64,
    /// The request lines of the faulted requests not repeated yet (but for idle closes, whose
    /// request was answered), with their counts.
    unanswered: Mutex<HashMap<String, u64>>,
}

struct Shared {
    seed: u64,
    /// Faulted share of requests, in basis points.
    rate_bp: AtomicU64,
    stall: Duration,
    counters: Counters,
}

impl Shared {
    /// The fault (if any) of the next request: request n of the proxy's life is faulted when a
    /// hash of (seed, n) falls under the rate; a second part of the hash picks the kind.
    fn draw(&self, request_line: &str) -> Option<Fault> {
        let c = &self.counters;
        {
            let mut unanswered = c.unanswered.lock().unwrap_or_else(|p| p.into_inner());
            if let Some(left) = unanswered.get_mut(request_line) {
                c.retries.fetch_add(1, Ordering::SeqCst);
                *left -= 1;
                if *left == 0 {
                    unanswered.remove(request_line);
                }
            }
        }
        let n = c.requests.fetch_add(1, Ordering::SeqCst);
        let r = splitmix(self.seed ^ splitmix(n));
        if r % 10_000 >= self.rate_bp.load(Ordering::SeqCst) {
            return None;
        }
        let kind = KINDS[((r >> 32) % KINDS.len() as u64) as usize];
        let i = KINDS.iter().position(|k| *k == kind).unwrap_or(0);
        c.faults[i].fetch_add(1, Ordering::SeqCst);
        if kind != Fault::IdleClose {
            let mut unanswered = c.unanswered.lock().unwrap_or_else(|p| p.into_inner());
            *unanswered.entry(request_line.to_string()).or_insert(0) += 1;
        }
        Some(kind)
    }
}

/// What went through the proxy in one stretch of a run.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
struct Tally {
    requests: u64,
    faults: BTreeMap<&'static str, u64>,
    retries: u64,
}

impl Tally {
    fn faults_total(&self) -> u64 {
        self.faults.values().sum()
    }
    fn describe(&self) -> String {
        let kinds: Vec<String> = KINDS
            .iter()
            .map(|k| {
                format!(
                    "{} {}",
                    self.faults.get(k.name()).copied().unwrap_or(0),
                    k.name()
                )
            })
            .collect();
        format!(
            "{} requests, {} faults ({}), {} retried",
            self.requests,
            self.faults_total(),
            kinds.join(", "),
            self.retries
        )
    }
}

/// An HTTP/1.1 proxy on 127.0.0.1 in front of a server, injecting [`Fault`]s into a seeded share
/// of requests. Keeps client connections alive (the server's `Connection: close` is not passed
/// on, so clients pool their connections to the proxy), and forwards each request on a fresh
/// connection to the server. A thread per client connection.
struct FaultProxy {
    proxy: Proxy,
    shared: Arc<Shared>,
}

impl FaultProxy {
    fn start(upstream: &str, seed: u64, stall: Duration) -> FaultProxy {
        let shared = Arc::new(Shared {
            seed,
            rate_bp: AtomicU64::new(0),
            stall,
            counters: Counters::default(),
        });
        let shared2 = shared.clone();
        let proxy = Proxy::start(
            upstream,
            usize::MAX,
            Duration::from_millis(1),
            move |client, target| {
                let _ = connection(client, target, &shared2);
            },
        );
        FaultProxy { proxy, shared }
    }

    fn endpoint(&self) -> String {
        self.proxy.endpoint()
    }

    /// Sets the faulted share (basis points) and zeroes the counts, returning those until now.
    fn set_rate(&self, bp: u32) -> Tally {
        let tally = self.tally();
        self.shared.rate_bp.store(bp.into(), Ordering::SeqCst);
        self.shared.counters.requests.store(0, Ordering::SeqCst);
        for f in &self.shared.counters.faults {
            f.store(0, Ordering::SeqCst);
        }
        self.shared.counters.retries.store(0, Ordering::SeqCst);
        self.shared
            .counters
            .unanswered
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clear();
        tally
    }

    fn tally(&self) -> Tally {
        let c = &self.shared.counters;
        Tally {
            requests: c.requests.load(Ordering::SeqCst),
            faults: KINDS
                .iter()
                .zip(&c.faults)
                .map(|(k, n)| (k.name(), n.load(Ordering::SeqCst)))
                .collect(),
            retries: c.retries.load(Ordering::SeqCst),
        }
    }
}

/// Closes `s` with a TCP reset (SO_LINGER 0) instead of a FIN.
fn reset(s: TcpStream) {
    use std::os::fd::AsRawFd;
    let linger = libc::linger {
        l_onoff: 1,
        l_linger: 0,
    };
    // SAFETY: a valid socket and a `linger` of the size given.
    unsafe {
        libc::setsockopt(
            s.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_LINGER,
            (&linger as *const libc::linger).cast(),
            std::mem::size_of::<libc::linger>() as libc::socklen_t,
        );
    }
    drop(s);
}

/// The server's answer to one request: the head to pass on (without its `Connection` headers)
/// and the body, and whether the body ran to the end of the connection (so the client's must
/// close too).
fn forward(target: &str, req: &Head, body: &[u8]) -> std::io::Result<(Vec<u8>, Vec<u8>, bool)> {
    let (resp, body, to_eof) = proxy::round_trip(target, req, body, Duration::from_secs(120))?;
    let mut head = Vec::new();
    for line in &resp.lines {
        let lower = String::from_utf8_lossy(line).to_ascii_lowercase();
        if lower.starts_with("connection:") || lower.starts_with("keep-alive:") {
            continue;
        }
        head.extend_from_slice(line);
    }
    if to_eof {
        head.extend_from_slice(b"Connection: close\r\n");
    }
    head.extend_from_slice(b"\r\n");
    Ok((head, body, to_eof))
}

/// A 500 or 503 of the proxy's own, in S3's error format (no body for a HEAD).
fn status_reply(code: u32, head_request: bool) -> Vec<u8> {
    let (reason, s3_code, message) = match code {
        503 => (
            "Service Unavailable",
            "SlowDown",
            "Please reduce your request rate.",
        ),
        _ => (
            "Internal Server Error",
            "InternalError",
            "We encountered an internal error.",
        ),
    };
    let body = format!(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<Error><Code>{s3_code}</Code><Message>{message} \
         (injected by tests/integration/faults.rs)</Message></Error>"
    );
    let mut out = format!(
        "HTTP/1.1 {code} {reason}\r\nContent-Type: application/xml\r\nContent-Length: {}\r\n\r\n",
        if head_request { 0 } else { body.len() }
    )
    .into_bytes();
    if !head_request {
        out.extend_from_slice(body.as_bytes());
    }
    out
}

/// Serves one client connection, request after request, until it closes or a fault ends it.
fn connection(client: TcpStream, target: &str, shared: &Shared) -> std::io::Result<()> {
    client.set_nonblocking(false)?;
    client.set_read_timeout(Some(Duration::from_secs(120)))?;
    let mut from_client = BufReader::new(client.try_clone()?);
    let mut to_client = client;
    loop {
        let Some(req) = proxy::read_head(&mut from_client)? else {
            return Ok(());
        };
        let fault = shared.draw(&req.start);
        if fault == Some(Fault::ResetMidRequest) {
            let half = req.length.unwrap_or(0) / 2;
            let _ = std::io::copy(&mut from_client.by_ref().take(half), &mut std::io::sink());
            reset(to_client);
            return Ok(());
        }
        let body = proxy::read_body(&mut from_client, req.length, req.chunked, false)?;
        let head_request = req.start.starts_with("HEAD ");
        match fault {
            Some(Fault::Status500) | Some(Fault::Status503) => {
                let code = if fault == Some(Fault::Status500) {
                    500
                } else {
                    503
                };
                to_client.write_all(&status_reply(code, head_request))?;
                to_client.flush()?;
                continue;
            }
            _ => {}
        }
        let (head, body, close) = forward(target, &req, &body)?;
        match fault {
            Some(Fault::ResetAfterServer) => {
                reset(to_client);
                return Ok(());
            }
            Some(Fault::Stall) => {
                std::thread::sleep(shared.stall);
                let _ = to_client.shutdown(std::net::Shutdown::Both);
                return Ok(());
            }
            _ => {}
        }
        to_client.write_all(&head)?;
        to_client.write_all(&body)?;
        to_client.flush()?;
        if close || fault == Some(Fault::IdleClose) {
            proxy::close_soon(&to_client);
            return Ok(());
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Failures: each must name the URL and a cause; counted, then run again once.

/// The non-zero exits (and step errors) of a run, each as its message.
#[derive(Default)]
struct Exits(Mutex<Vec<String>>);

impl Exits {
    /// Checks that a failure's message names `url` and a cause, and records it.
    fn record(&self, what: &str, url: &str, message: &str) {
        assert!(
            message.contains(url),
            "{what} failed without naming the exchange {url}:\n{message}"
        );
        let cause = message
            .lines()
            .find(|l| l.contains(url))
            .map(|l| l.replacen(url, "", 1))
            .unwrap_or_default();
        assert!(
            cause.trim_matches(|c: char| !c.is_alphanumeric()).len() > 10,
            "{what} failed naming {url} but no cause:\n{message}"
        );
        assert!(!message.contains("panicked"), "{what} panicked:\n{message}");
        eprintln!("{what} failed (run again): {}", message.trim());
        self.0
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(message.to_string());
    }

    fn count(&self) -> usize {
        self.0.lock().unwrap_or_else(|p| p.into_inner()).len()
    }
}

/// `fil ARGS` in `dir` with `env`: a non-zero exit is checked and recorded, and the command run
/// once more, which must exit 0. Returns stdout.
fn fil_retried(
    dir: &Path,
    args: &[&str],
    env: &[(&str, String)],
    url: &str,
    exits: &Exits,
) -> String {
    let mut out = fil_env(dir, args, env);
    if !out.status.success() {
        let what = format!("`fil {}` ({})", args.join(" "), out.status);
        exits.record(&what, url, &String::from_utf8_lossy(&out.stderr));
        out = fil_env(dir, args, env);
    }
    assert!(
        out.status.success(),
        "`fil {}` failed twice ({}):\n{}",
        args.join(" "),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// An error with its sources, one per line.
fn chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        out.push('\n');
        out.push_str(&s.to_string());
        source = s.source();
    }
    out
}

// ---------------------------------------------------------------------------------------------
// The online pipeline's three robots.

/// Per robot one 5 s drive of its style per round (`<sensor>-w<t>.parquet`), and the cloud's
/// unlabeled three-sensor drive `cloud.parquet`; built once.
fn online_data() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = scratch("faults-online-data");
        for (i, (sensor, style)) in SENSORS
            .iter()
            .zip(["town", "suburb", "industrial"])
            .enumerate()
        {
            for t in 1..=ROUNDS {
                let seed = format!("{}", 10 * (i + 1) + t as usize);
                let mcap = format!("{sensor}-w{t}.mcap");
                record(&d, style, &seed, "5", &mcap);
                render(&d, &mcap, sensor, &format!("{sensor}-w{t}.parquet"));
            }
        }
        let cameras = "rgb,depth,semantic";
        record_cameras(&d, "countryside", "61", "10", cameras, "cloud.mcap");
        render_unlabeled(&d, "cloud.mcap", cameras, "cloud.parquet");
        d.keep()
    })
}

/// Four rounds of the three robots and the cloud on `url`, in `dir`, then each robot's transfer
/// of its sensor's last guide (`<sensor>/transferred.safetensors`). Returns the wall time.
fn online(url: &str, dir: &Path, env: &[(&str, String)], exits: &Exits) -> Duration {
    let data = online_data();
    let start = Instant::now();
    for t in 1..=ROUNDS {
        let round = t.to_string();
        for sensor in SENSORS {
            let file = data
                .join(format!("{sensor}-w{t}.parquet"))
                .display()
                .to_string();
            let mut args = vec![
                "robot",
                "--exchange",
                url,
                "--id",
                sensor,
                "--sensor",
                sensor,
                "--data",
                &file,
                "--from-round",
                &round,
                "--rounds",
                "1",
                "--q",
                "1",
                "--no-guide",
                "-o",
                sensor,
            ];
            args.extend_from_slice(&TRAIN);
            let out = fil_retried(dir, &args, env, url, exits);
            assert!(out.contains(&format!("uploaded {sensor}#{t}")), "{out}");
        }
        let cloud = data.join("cloud.parquet").display().to_string();
        let mut args = vec![
            "cloud",
            "serve",
            "--exchange",
            url,
            "--data",
            &cloud,
            "--work",
            "cloud",
            "--once",
            "--min-uploads",
            "3",
        ];
        args.extend_from_slice(&TRAIN);
        let out = fil_retried(dir, &args, env, url, exits);
        assert!(out.contains("3 accepted"), "round {t}: {out}");
    }
    for sensor in SENSORS {
        let guide = format!("exchange+{url}#{sensor}/{ROUNDS}");
        let file = data
            .join(format!("{sensor}-w{ROUNDS}.parquet"))
            .display()
            .to_string();
        let out = format!("{sensor}/transferred.safetensors");
        let mut args = vec![
            "transfer",
            "--guide",
            &guide,
            "--data",
            &file,
            "--model-id",
            sensor,
            "-o",
            &out,
        ];
        args.extend_from_slice(&TRAIN);
        fil_retried(dir, &args, env, url, exits);
    }
    start.elapsed()
}

/// Every upload once with one ack (accepted, naming its manifest and blob), every generation
/// 1..=N without a gap, each holding no robot twice and only acked uploads.
fn check_exchange(ex: &Exchange, expected: &BTreeSet<UploadId>, sensors: &[&str]) {
    let snap = ex.snapshot().expect("snapshot");
    assert!(snap.problems.is_empty(), "{:?}", snap.problems);
    assert_eq!(&snap.uploads, expected, "an upload is missing or extra");
    assert!(snap.pending().is_empty(), "unacked: {:?}", snap.pending());
    assert_eq!(snap.acks.len(), expected.len(), "one ack per upload");
    for (id, ack) in &snap.acks {
        assert_eq!(ack.verdict, Verdict::Accepted, "{id}: {:?}", ack.reason);
        let (m, sha) = ex.upload(id).expect("an upload manifest");
        assert_eq!(
            ack.manifest_sha256.as_deref(),
            Some(sha.as_str()),
            "{id}'s ack"
        );
        assert_eq!(ack.blob.as_ref(), Some(&m.blob), "{id}'s ack");
    }
    for sensor in sensors {
        let numbers = ex.generations(sensor).expect("generations");
        assert!(!numbers.is_empty(), "no {sensor} generation");
        assert_eq!(
            numbers,
            (1..=numbers.len() as u64).collect::<Vec<_>>(),
            "a gap in the {sensor} generations"
        );
        for g in generations(ex, sensor) {
            let robots: BTreeSet<&str> =
                g.uploads.iter().map(|i| i.upload.robot.as_str()).collect();
            assert_eq!(
                robots.len(),
                g.uploads.len(),
                "{sensor}/{}: a robot twice",
                g.generation
            );
            for i in &g.uploads {
                assert!(
                    snap.acks.contains_key(&i.upload),
                    "{sensor}/{}: {} unacked",
                    g.generation,
                    i.upload
                );
            }
        }
    }
}

#[test]
fn three_robots_four_rounds_through_five_percent_faults_on_s3() {
    let Some((store, endpoint)) = s3() else {
        return;
    };
    online_data();
    let proxy = FaultProxy::start(&endpoint, SEED, STALL);
    let env = vec![
        ("AWS_ENDPOINT", proxy.endpoint()),
        ("AWS_ALLOW_HTTP", "true".to_string()),
        ("AWS_TIMEOUT", CLIENT_TIMEOUT.to_string()),
    ];
    let mut runs = Vec::new();
    for (tag, bp) in [("clean", 0), ("faulty", FAULT_BP)] {
        let dir = scratch(&format!("faults-online-{tag}"));
        let url = store.fresh(&format!("faults-online-{tag}"));
        let exits = Exits::default();
        proxy.set_rate(bp);
        let wall = online(&url, &dir, &env, &exits);
        let tally = proxy.set_rate(0);
        eprintln!(
            "three robots, {ROUNDS} rounds, {tag} ({} bp faults): {:.1} s, {}, {} non-zero exits",
            bp,
            wall.as_secs_f64(),
            tally.describe(),
            exits.count()
        );
        runs.push((url, dir, wall, tally));
    }
    let (clean, faulty) = (&runs[0], &runs[1]);
    eprintln!(
        "three robots: {} faults injected, {} requests repeated after a fault (the retries), {} \
         requests more than without faults, {:+.1} s of wall time",
        faulty.3.faults_total(),
        faulty.3.retries,
        faulty.3.requests as i64 - clean.3.requests as i64,
        faulty.2.as_secs_f64() - clean.2.as_secs_f64()
    );
    assert!(
        faulty.3.faults_total() > 0,
        "no fault was injected: {}",
        faulty.3.describe()
    );

    // Read back straight from the server (this process's AWS_ENDPOINT).
    let expected: BTreeSet<UploadId> = SENSORS
        .iter()
        .flat_map(|s| {
            (1..=ROUNDS).map(move |seq| UploadId {
                robot: s.to_string(),
                seq,
            })
        })
        .collect();
    let ex_clean = Exchange::open(&clean.0).expect("the fault-free exchange");
    let ex_faulty = Exchange::open(&faulty.0).expect("the faulted exchange");
    for ex in [&ex_clean, &ex_faulty] {
        check_exchange(ex, &expected, &SENSORS);
    }
    // Generation t of each sensor fuses round t of every robot.
    for sensor in SENSORS {
        let gens = generations(&ex_faulty, sensor);
        assert_eq!(gens.len() as u64, ROUNDS, "{sensor}: {gens:?}");
        for g in &gens {
            let inputs: Vec<UploadId> = g.uploads.iter().map(|i| i.upload.clone()).collect();
            let want: Vec<UploadId> = ["depth", "rgb", "semantic"]
                .iter()
                .map(|r| UploadId {
                    robot: r.to_string(),
                    seq: g.generation,
                })
                .collect();
            assert_eq!(inputs, want, "{sensor}/{}", g.generation);
        }
        // The same manifests and guide bytes as without faults.
        assert_eq!(
            gens,
            generations(&ex_clean, sensor),
            "{sensor}'s generations differ"
        );
        for g in &gens {
            let a = ex_faulty.guide(g, GUIDE_LIMIT).expect("a guide");
            let b = ex_clean.guide(g, GUIDE_LIMIT).expect("a guide");
            assert!(
                a == b,
                "{sensor}/{}: the guide's bytes differ",
                g.generation
            );
        }
        let a = read(&faulty.1.join(sensor).join("transferred.safetensors"));
        let b = read(&clean.1.join(sensor).join("transferred.safetensors"));
        assert!(a == b, "{sensor}: the transferred model differs");
    }
    for id in &expected {
        assert_eq!(
            ex_faulty.upload(id).expect("upload"),
            ex_clean.upload(id).expect("upload"),
            "{id}"
        );
        assert_eq!(
            ex_faulty.ack_of(id).expect("ack"),
            ex_clean.ack_of(id).expect("ack"),
            "{id}"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// The fleet (as tests/integration/fleet.rs), in a child process: fil-steps opens its exchanges from the
// process's variables, so the fleet runs in this test binary started again ([`fleet_child`]) with
// `AWS_ENDPOINT` on the proxy, while this process keeps the server's for reading back.

/// The fleet's data ([`common::fleet::build_data`]), built once; in the child, the parent's
/// folder (`FIL_FAULTS_FLEET_DATA`).
fn fleet_data() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| match std::env::var_os("FIL_FAULTS_FLEET_DATA") {
        Some(d) => PathBuf::from(d),
        None => crate::common::fleet::build_data("faults-fleet-data"),
    })
}

fn cloud_pass(url: &str, dir: &Path, worker: usize, exits: &Exits) {
    let a = crate::common::fleet::serve_args(url, fleet_data(), dir, worker);
    if let Err(e) = fil_steps::cloud::serve(&a) {
        exits.record(&format!("cloud worker {worker}'s pass"), url, &chain(&e));
        fil_steps::cloud::serve(&a).unwrap_or_else(|e| panic!("cloud worker {worker}, twice: {e}"));
    }
}

fn robot_upload(url: &str, dir: &Path, k: usize, seq: u64, exits: &Exits) {
    let a = crate::common::fleet::robot_args(url, fleet_data(), dir, k, seq);
    if let Err(e) = fil_steps::robot::run(&a) {
        exits.record(&format!("robot {k} upload {seq}"), url, &chain(&e));
        fil_steps::robot::run(&a).unwrap_or_else(|e| panic!("robot {k} upload {seq}, twice: {e}"));
    }
}

/// The fleet on `url` ([`common::fleet::drive`]), then a last pass. Returns the wall time.
fn fleet(url: &str, dir: &Path, exits: &Exits) -> Duration {
    std::fs::create_dir_all(dir.join("models")).expect("models folder");
    fleet_data();
    let start = Instant::now();
    crate::common::fleet::drive(
        |k, seq| robot_upload(url, dir, k, seq, exits),
        |worker| cloud_pass(url, dir, worker, exits),
    );
    cloud_pass(url, dir, 0, exits);
    start.elapsed()
}

/// The fleet of [`a_hundred_robots_through_five_percent_faults_on_s3`], which starts this binary
/// again to run it: on `FIL_FAULTS_FLEET_URL` in `FIL_FAULTS_FLEET_DIR`, printing its wall time
/// and step errors on a `fleet:` line.
#[test]
#[ignore = "the child half of a_hundred_robots_through_five_percent_faults_on_s3"]
fn fleet_child() {
    let var = |k: &str| std::env::var(k).unwrap_or_else(|_| panic!("{k} is not set"));
    let (url, dir) = (
        var("FIL_FAULTS_FLEET_URL"),
        PathBuf::from(var("FIL_FAULTS_FLEET_DIR")),
    );
    let exits = Exits::default();
    let wall = fleet(&url, &dir, &exits);
    eprintln!(
        "fleet: {:.3} s, {} step errors",
        wall.as_secs_f64(),
        exits.count()
    );
}

/// Runs [`fleet_child`] on a fresh URL in the folder `dir`, its exchanges through `proxy` with
/// `bp` basis points of faults. Returns the URL, the fleet's wall time, its step errors and what
/// went through the proxy.
fn fleet_through(
    proxy: &FaultProxy,
    store: &Store,
    dir: &Path,
    tag: &str,
    bp: u32,
) -> (String, f64, u64, Tally) {
    let url = store.fresh(&format!("faults-fleet-{tag}"));
    proxy.set_rate(bp);
    let out = Command::new(std::env::current_exe().expect("the test binary"))
        .args([
            "--exact",
            "faults::fleet_child",
            "--ignored",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env("FIL_FAULTS_FLEET_URL", &url)
        .env("FIL_FAULTS_FLEET_DIR", dir)
        .env("FIL_FAULTS_FLEET_DATA", fleet_data())
        .env("AWS_ENDPOINT", proxy.endpoint())
        .env("AWS_ALLOW_HTTP", "true")
        .env("AWS_TIMEOUT", CLIENT_TIMEOUT)
        .output()
        .expect("running the fleet's child");
    let tally = proxy.set_rate(0);
    let err = String::from_utf8_lossy(&out.stderr);
    for line in err.lines().filter(|l| l.contains("failed (run again)")) {
        eprintln!("{line}");
    }
    assert!(
        out.status.success(),
        "the fleet ({tag}) failed ({}):\n{}",
        out.status,
        err.lines()
            .rev()
            .take(60)
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect::<Vec<_>>()
            .join("\n")
    );
    let line = err
        .lines()
        .find_map(|l| l.strip_prefix("fleet: "))
        .unwrap_or_else(|| panic!("no `fleet:` line from the child:\n{err}"));
    let mut words = line.split_whitespace();
    let wall: f64 = words
        .next()
        .and_then(|w| w.parse().ok())
        .expect("the fleet's wall time");
    let errors: u64 = words
        .nth(1)
        .and_then(|w| w.parse().ok())
        .expect("the fleet's step errors");
    eprintln!(
        "{ROBOTS} robots, {tag} ({bp} bp faults): {wall:.1} s, {}, {errors} step errors",
        tally.describe()
    );
    (url, wall, errors, tally)
}

/// The fleet through 5 % faults: every upload once with one ack, no gap in the generations, the
/// last one fusing every robot's latest upload, and its guide rebuilt byte for byte by a
/// fault-free `fil cloud replay` straight from the server. (The fleet's two workers race, so a
/// second fleet run would not number its generations the same, and the guide's model id carries
/// the number.) With `FIL_FAULTS_BASELINE` set, a fault-free fleet runs first, for the wall time
/// without faults.
#[test]
fn a_hundred_robots_through_five_percent_faults_on_s3() {
    let Some((store, endpoint)) = s3() else {
        return;
    };
    fleet_data();
    let proxy = FaultProxy::start(&endpoint, SEED + 1, STALL);
    let dir = scratch("faults-fleet-run");
    let clean = std::env::var_os("FIL_FAULTS_BASELINE")
        .map(|_| fleet_through(&proxy, &store, &scratch("faults-fleet-clean"), "clean", 0));
    let (url, wall, _, tally) = fleet_through(&proxy, &store, &dir, "faulty", FAULT_BP);
    eprintln!(
        "{ROBOTS} robots: {} faults injected, {} requests repeated after a fault (the retries){}",
        tally.faults_total(),
        tally.retries,
        clean.map_or_else(
            || " (FIL_FAULTS_BASELINE unset: no fault-free fleet to compare)".to_string(),
            |(_, clean_wall, _, clean_tally)| format!(
                ", {} requests more than without faults, {:+.1} s of wall time",
                tally.requests as i64 - clean_tally.requests as i64,
                wall - clean_wall
            )
        )
    );
    assert!(
        tally.faults_total() > 0,
        "no fault was injected: {}",
        tally.describe()
    );

    // Read back straight from the server (this process's AWS_ENDPOINT).
    let expected = crate::common::fleet::uploads();
    let ex = Exchange::open(&url).expect("opening the exchange");
    check_exchange(&ex, &expected, &["rgb"]);
    let last = generations(&ex, "rgb").pop().expect("a generation");
    let inputs: Vec<UploadId> = last.uploads.iter().map(|i| i.upload.clone()).collect();
    assert_eq!(
        inputs,
        crate::common::fleet::latest(),
        "the last generation fuses every robot's latest upload"
    );
    let n = last.generation.to_string();
    let data = fleet_data().join("cloud.parquet").display().to_string();
    let replay = ok(
        &dir,
        &[
            "cloud",
            "replay",
            "--exchange",
            &url,
            "--generation",
            &n,
            "--sensor",
            "rgb",
            "--data",
            &data,
            "-o",
            "replayed.safetensors",
        ],
    );
    let said = String::from_utf8_lossy(&replay.stdout);
    assert!(
        said.contains(&format!("replayed rgb/{n}: identical")),
        "{said}"
    );
    let published = ex.guide(&last, GUIDE_LIMIT).expect("the last guide");
    assert!(
        read(&dir.join("replayed.safetensors")) == published,
        "the fault-free replay of rgb/{n} differs from the published guide"
    );
}
