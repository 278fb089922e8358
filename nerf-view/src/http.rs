//! The HTTP side: a request's head read without consuming it (a WebSocket upgrade is then
//! handed to tungstenite whole), the token check, and the only three answers: the page, the
//! socket, or an error. No path from a request ever reaches the filesystem.

use std::io::Write;
use std::net::TcpStream;
use std::time::{Duration, Instant};

/// The page, with its script and style inline.
pub const PAGE: &str = include_str!("../assets/index.html");
/// The largest request head accepted, bytes.
pub const MAX_HEAD: usize = 16 * 1024;
/// How long a client has to send its request head.
const HEAD_TIMEOUT: Duration = Duration::from_secs(5);

/// A request's head, as far as the server cares.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Head {
    /// `GET`, ...
    pub method: String,
    /// The path, without the query.
    pub path: String,
    /// The `token` query parameter, if any.
    pub token: Option<String>,
    /// Whether it asks for a WebSocket.
    pub upgrade: bool,
}

/// What to answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Route {
    /// The page.
    Page,
    /// The WebSocket.
    Socket,
    /// An error status with its reason.
    Error(u16, &'static str),
}

/// Parses a complete request head (`None` until it is complete).
///
/// # Errors
/// A reason when it is not HTTP.
pub fn parse_head(bytes: &[u8]) -> Result<Option<Head>, &'static str> {
    let mut headers = [httparse::EMPTY_HEADER; 48];
    let mut req = httparse::Request::new(&mut headers);
    match req.parse(bytes) {
        Ok(httparse::Status::Partial) => Ok(None),
        Ok(httparse::Status::Complete(_)) => {
            let target = req.path.unwrap_or("/");
            let (path, query) = target.split_once('?').unwrap_or((target, ""));
            let token = query
                .split('&')
                .filter_map(|kv| kv.split_once('='))
                .find(|(k, _)| *k == "token")
                .map(|(_, v)| v.to_string());
            let upgrade = req.headers.iter().any(|h| {
                h.name.eq_ignore_ascii_case("upgrade")
                    && String::from_utf8_lossy(h.value).eq_ignore_ascii_case("websocket")
            });
            Ok(Some(Head {
                method: req.method.unwrap_or("").to_string(),
                path: path.to_string(),
                token,
                upgrade,
            }))
        }
        Err(_) => Err("not an HTTP request"),
    }
}

/// Compares without an early exit, so the time taken does not tell how much of a guess
/// was right.
pub fn same_token(a: &str, b: &str) -> bool {
    a.len() == b.len()
        && a.bytes()
            .zip(b.bytes())
            .fold(0u8, |acc, (x, y)| acc | (x ^ y))
            == 0
}

/// Where a request goes, given the token the server demands (if any).
pub fn route(head: &Head, token: Option<&str>) -> Route {
    if let Some(expected) = token
        && !head
            .token
            .as_deref()
            .is_some_and(|t| same_token(t, expected))
    {
        return Route::Error(403, "a token is required: open the URL nerf view printed");
    }
    if head.method != "GET" {
        return Route::Error(405, "only GET");
    }
    match (head.path.as_str(), head.upgrade) {
        ("/" | "/index.html", false) => Route::Page,
        ("/ws", true) => Route::Socket,
        ("/ws", false) => Route::Error(400, "a WebSocket upgrade is expected here"),
        _ => Route::Error(
            404,
            "not found: this server serves its page and socket only",
        ),
    }
}

/// Reads the head by peeking (the bytes stay in the socket).
///
/// # Errors
/// A reason for a head that is too large, too slow, or not HTTP.
pub fn peek_head(stream: &TcpStream) -> Result<Head, &'static str> {
    let start = Instant::now();
    let mut buf = vec![0u8; MAX_HEAD];
    let mut last = 0;
    stream
        .set_read_timeout(Some(Duration::from_millis(200)))
        .map_err(|_| "the connection failed")?;
    loop {
        match stream.peek(&mut buf) {
            Ok(0) => return Err("the connection closed"),
            Ok(n) => {
                if let Some(head) = parse_head(&buf[..n])? {
                    return Ok(head);
                }
                if n == MAX_HEAD {
                    return Err("a request head over 16 KiB");
                }
                if n == last {
                    std::thread::sleep(Duration::from_millis(10));
                }
                last = n;
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) => return Err("the connection failed"),
        }
        if start.elapsed() > HEAD_TIMEOUT {
            return Err("no complete request head within 5 s");
        }
    }
}

/// Consumes the head's bytes, so an error answer is not read back as a request.
fn drain_head(stream: &mut TcpStream) {
    use std::io::Read;
    let mut buf = vec![0u8; MAX_HEAD];
    let mut peek = vec![0u8; MAX_HEAD];
    if let Ok(n) = stream.peek(&mut peek) {
        let end = peek[..n]
            .windows(4)
            .position(|w| w == b"\r\n\r\n")
            .map_or(n, |p| p + 4);
        let _ = stream.read_exact(&mut buf[..end]);
    }
}

/// Writes a whole response and closes.
pub fn respond(stream: &mut TcpStream, status: u16, content_type: &str, body: &[u8]) {
    drain_head(stream);
    let reason = match status {
        200 => "OK",
        400 => "Bad Request",
        403 => "Forbidden",
        404 => "Not Found",
        405 => "Method Not Allowed",
        503 => "Service Unavailable",
        _ => "Error",
    };
    let head = format!(
        "HTTP/1.1 {status} {reason}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nX-Content-Type-Options: nosniff\r\nContent-Security-Policy: default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; img-src blob: data:; connect-src 'self'\r\nConnection: close\r\n\r\n",
        body.len()
    );
    let _ = stream.set_write_timeout(Some(Duration::from_secs(5)));
    let _ = stream.write_all(head.as_bytes());
    let _ = stream.write_all(body);
    let _ = stream.flush();
}

#[cfg(test)]
mod tests {
    use super::*;

    fn head(text: &str) -> Head {
        parse_head(text.as_bytes()).unwrap().unwrap()
    }

    #[test]
    fn heads_route_to_the_page_the_socket_or_an_error() {
        let page = head("GET /?token=abc HTTP/1.1\r\nHost: x\r\n\r\n");
        assert_eq!(page.token.as_deref(), Some("abc"));
        assert_eq!(route(&page, Some("abc")), Route::Page);
        assert_eq!(route(&page, None), Route::Page);
        assert!(matches!(route(&page, Some("abd")), Route::Error(403, _)));
        let no_token = head("GET / HTTP/1.1\r\n\r\n");
        assert!(matches!(
            route(&no_token, Some("abc")),
            Route::Error(403, _)
        ));
        let ws = head("GET /ws HTTP/1.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\r\n");
        assert_eq!(route(&ws, None), Route::Socket);
        for path in [
            "/../etc/passwd",
            "/assets/../../x",
            "/index.html/..",
            "/favicon.ico",
        ] {
            let h = head(&format!("GET {path} HTTP/1.1\r\n\r\n"));
            assert!(matches!(route(&h, None), Route::Error(404, _)), "{path}");
        }
        let post = head("POST / HTTP/1.1\r\n\r\n");
        assert!(matches!(route(&post, None), Route::Error(405, _)));
        assert_eq!(parse_head(b"GET / HTTP/1.1\r\nHost"), Ok(None));
        assert!(parse_head(b"\x16\x03\x01 tls hello").is_err());
    }

    #[test]
    fn tokens_compare_whole() {
        assert!(same_token("abc", "abc"));
        assert!(!same_token("abc", "abd"));
        assert!(!same_token("abc", "abcd"));
        assert!(!same_token("", "a"));
    }
}
