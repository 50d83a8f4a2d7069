//! HTTP/1.1 proxies on 127.0.0.1 in front of a store's local server, for the tests of real
//! networks: [`Proxy`], the listener that serves each client connection on a thread of its own,
//! and just enough HTTP/1.1 framing ([`read_head`], [`read_body`], [`round_trip`]) to pass
//! requests and responses on. `exchange.rs` builds on it a proxy that closes every connection
//! after one response, `faults.rs` one that injects faults.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

/// A listener on a free port of 127.0.0.1 in front of a server; stops accepting when dropped.
pub struct Proxy {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    accept: Option<JoinHandle<()>>,
}

impl Proxy {
    /// Starts one in front of `upstream` (`http://host:port`): each client connection is given,
    /// on a thread of its own, to `serve` with the server's `host:port`. It accepts at most
    /// `max_connections` connections, and waits `poll` between looks when none is pending.
    pub fn start<F>(upstream: &str, max_connections: usize, poll: Duration, serve: F) -> Proxy
    where
        F: Fn(TcpStream, &str) + Send + Sync + 'static,
    {
        let target = upstream
            .strip_prefix("http://")
            .unwrap_or(upstream)
            .trim_end_matches('/')
            .to_string();
        let listener = TcpListener::bind("127.0.0.1:0").expect("binding the proxy");
        listener.set_nonblocking(true).expect("nonblocking");
        let addr = listener.local_addr().expect("proxy address");
        let stop = Arc::new(AtomicBool::new(false));
        let (stop2, serve) = (stop.clone(), Arc::new(serve));
        let accept = std::thread::spawn(move || {
            let mut accepted = 0;
            while !stop2.load(Ordering::SeqCst) && accepted < max_connections {
                match listener.accept() {
                    Ok((client, _)) => {
                        accepted += 1;
                        let (target, serve) = (target.clone(), serve.clone());
                        std::thread::spawn(move || serve(client, &target));
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                        std::thread::sleep(poll);
                    }
                    Err(_) => break,
                }
            }
        });
        Proxy {
            addr,
            stop,
            accept: Some(accept),
        }
    }

    /// The endpoint to give a client instead of the server's.
    pub fn endpoint(&self) -> String {
        format!("http://{}", self.addr)
    }
}

impl Drop for Proxy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.accept.take() {
            let _ = t.join();
        }
    }
}

/// A message head: the start line, the lines as read (the start line and each header, with its
/// line ending) and the body's framing.
pub struct Head {
    pub start: String,
    pub lines: Vec<Vec<u8>>,
    pub length: Option<u64>,
    pub chunked: bool,
}

impl Head {
    /// The head to send: its lines and the blank line.
    pub fn bytes(&self) -> Vec<u8> {
        let mut raw = self.lines.concat();
        raw.extend_from_slice(b"\r\n");
        raw
    }
}

/// Reads a head through its blank line; `None` when the peer closed before sending anything.
pub fn read_head(from: &mut impl BufRead) -> std::io::Result<Option<Head>> {
    let mut head = Head {
        start: String::new(),
        lines: Vec::new(),
        length: None,
        chunked: false,
    };
    loop {
        let mut line = Vec::new();
        if from.read_until(b'\n', &mut line)? == 0 {
            if head.start.is_empty() {
                return Ok(None);
            }
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
        let text = String::from_utf8_lossy(&line).trim_end().to_string();
        if head.start.is_empty() {
            head.start = text;
            head.lines.push(line);
            continue;
        }
        if text.is_empty() {
            return Ok(Some(head));
        }
        if let Some((k, v)) = text.split_once(':') {
            let (k, v) = (k.trim().to_ascii_lowercase(), v.trim());
            if k == "content-length" {
                head.length = v.parse().ok();
            } else if k == "transfer-encoding" && v.to_ascii_lowercase().contains("chunked") {
                head.chunked = true;
            }
        }
        head.lines.push(line);
    }
}

/// Reads a body framed by `length` or chunks (as raw bytes, chunk framing included); with
/// neither, to the end of `from` when `to_eof`, else nothing.
pub fn read_body(
    from: &mut impl BufRead,
    length: Option<u64>,
    chunked: bool,
    to_eof: bool,
) -> std::io::Result<Vec<u8>> {
    let mut out = Vec::new();
    if chunked {
        loop {
            let mut line = Vec::new();
            if from.read_until(b'\n', &mut line)? == 0 {
                return Err(std::io::ErrorKind::UnexpectedEof.into());
            }
            out.extend_from_slice(&line);
            let text = String::from_utf8_lossy(&line).into_owned();
            let size = text.trim().split(';').next().unwrap_or("");
            let size = u64::from_str_radix(size, 16)
                .map_err(|_| std::io::Error::other(format!("bad chunk size {text:?}")))?;
            if size == 0 {
                // Trailers, through the blank line.
                loop {
                    let mut t = Vec::new();
                    if from.read_until(b'\n', &mut t)? == 0 {
                        return Ok(out);
                    }
                    out.extend_from_slice(&t);
                    if t == b"\r\n" || t == b"\n" {
                        return Ok(out);
                    }
                }
            }
            // The chunk and its CRLF.
            let mut chunk = Vec::new();
            from.take(size + 2).read_to_end(&mut chunk)?;
            out.extend_from_slice(&chunk);
        }
    }
    match length {
        Some(n) => {
            from.take(n).read_to_end(&mut out)?;
            if (out.len() as u64) < n {
                return Err(std::io::ErrorKind::UnexpectedEof.into());
            }
        }
        None if to_eof => {
            from.read_to_end(&mut out)?;
        }
        None => {}
    }
    Ok(out)
}

/// Sends the request `req` with its `body` to `target` (`host:port`) on a fresh connection,
/// reading with the timeout `limit`, and reads the response: its head, its body (none for a HEAD
/// request or a 1xx, 204 or 304 response) and whether that body ran to the end of the connection
/// (it had neither a length nor chunks).
pub fn round_trip(
    target: &str,
    req: &Head,
    body: &[u8],
    limit: Duration,
) -> std::io::Result<(Head, Vec<u8>, bool)> {
    let server = TcpStream::connect(target)?;
    server.set_read_timeout(Some(limit))?;
    let mut to_server = server.try_clone()?;
    let mut raw = req.bytes();
    raw.extend_from_slice(body);
    to_server.write_all(&raw)?;
    to_server.flush()?;
    let mut from_server = BufReader::new(server);
    let resp = read_head(&mut from_server)?.ok_or(std::io::ErrorKind::UnexpectedEof)?;
    let code: u32 = resp
        .start
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let bodiless = req.start.starts_with("HEAD ") || code / 100 == 1 || code == 204 || code == 304;
    let to_eof = !bodiless && resp.length.is_none() && !resp.chunked;
    let body = if bodiless {
        Vec::new()
    } else {
        read_body(&mut from_server, resp.length, resp.chunked, true)?
    };
    Ok((resp, body, to_eof))
}

/// Closes a client's connection after a reply, without notice: a moment later (long enough for a
/// client that reuses the connection to have started its next request), both ways.
pub fn close_soon(client: &TcpStream) {
    std::thread::sleep(Duration::from_millis(5));
    let _ = client.shutdown(std::net::Shutdown::Both);
}
