//! A trained scene in the browser. [`Server::bind`] listens (127.0.0.1 by default; any other
//! address demands a random token, printed in the URL), [`Server::serve`] answers with one
//! embedded page and a WebSocket: the page sends camera moves ([`protocol::Request`]), the
//! server renders the view progressively (a small preview at once, the full frame when the
//! camera stands still, superseded frames never rendered) and sends it back. [`Live`] shows a
//! run while it trains: a trainer observer that publishes a copy of the model every few
//! seconds while a page is open, rendered on a small pool of its own ([`Scene::while_training`]).
//!
//! Safe to leave running: no path from a request reaches the filesystem, a malformed,
//! oversized or unknown message closes that one connection (and is logged), at most
//! [`ViewOptions::max_clients`] pages are served at once (the rest get a 503), and a page
//! that stops reading is dropped after a write timeout without blocking anyone else.
#![deny(missing_docs)]

pub mod frame;
pub mod http;
mod live;
pub mod protocol;
mod scene;
mod session;

use std::net::{IpAddr, SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

pub use live::Live;
pub use scene::{Scene, SceneCamera};

/// How many following ports are tried when the one asked for is taken.
pub const PORT_TRIES: u16 = 20;

/// Where and how to serve.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ViewOptions {
    /// The address to bind (127.0.0.1: this machine only).
    pub host: IpAddr,
    /// The port (the next free one when taken).
    pub port: u16,
    /// Pages served at once.
    pub max_clients: usize,
    /// Require this token even on loopback (a token is always required elsewhere).
    pub token: Option<String>,
}

impl Default for ViewOptions {
    fn default() -> Self {
        Self {
            host: IpAddr::from([127, 0, 0, 1]),
            port: 7007,
            max_clients: 4,
            token: None,
        }
    }
}

/// What can go wrong starting the server.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    /// No port could be bound.
    #[error("cannot listen on {host} ports {first}-{last}: {source}")]
    Bind {
        /// The address.
        host: IpAddr,
        /// The first port tried.
        first: u16,
        /// The last.
        last: u16,
        /// The last error.
        source: std::io::Error,
    },
    /// The OS random source failed (for the token).
    #[error("no random token: {0}")]
    Random(String),
}

/// A bound server.
#[derive(Debug)]
pub struct Server {
    listener: TcpListener,
    /// The address it listens on.
    pub addr: SocketAddr,
    /// The token requests must carry, if any.
    pub token: Option<String>,
    /// The port asked for, when it was taken and another was bound.
    pub port_taken: Option<u16>,
    max_clients: usize,
}

/// A random token of 32 hexadecimal digits from the OS.
///
/// # Errors
/// [`ViewError::Random`].
pub fn random_token() -> Result<String, ViewError> {
    use rand::TryRngCore;
    let mut bytes = [0u8; 16];
    rand::rngs::OsRng
        .try_fill_bytes(&mut bytes)
        .map_err(|e| ViewError::Random(e.to_string()))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

impl Server {
    /// Binds `options.host` at the first free port from `options.port`.
    ///
    /// # Errors
    /// [`ViewError::Bind`] when none of [`PORT_TRIES`] ports is free; [`ViewError::Random`].
    pub fn bind(options: &ViewOptions) -> Result<Self, ViewError> {
        let token = match (&options.token, options.host.is_loopback()) {
            (Some(t), _) => Some(t.clone()),
            (None, true) => None,
            (None, false) => Some(random_token()?),
        };
        let last = options.port.saturating_add(PORT_TRIES - 1);
        let mut error = None;
        for port in options.port..=last {
            match TcpListener::bind((options.host, port)) {
                Ok(listener) => {
                    let addr = listener.local_addr().map_err(|source| ViewError::Bind {
                        host: options.host,
                        first: options.port,
                        last,
                        source,
                    })?;
                    return Ok(Self {
                        listener,
                        addr,
                        token,
                        port_taken: (port != options.port).then_some(options.port),
                        max_clients: options.max_clients.max(1),
                    });
                }
                Err(e) => error = Some(e),
            }
            if options.port == 0 {
                break;
            }
        }
        Err(ViewError::Bind {
            host: options.host,
            first: options.port,
            last,
            source: error.unwrap_or_else(|| std::io::Error::other("no port")),
        })
    }

    /// The page's URL (with the token when there is one).
    pub fn url(&self) -> String {
        let host = match self.addr.ip() {
            IpAddr::V4(v4) if v4.is_unspecified() => "127.0.0.1".to_string(),
            IpAddr::V6(v6) if v6.is_unspecified() => "[::1]".to_string(),
            IpAddr::V6(v6) => format!("[{v6}]"),
            ip => ip.to_string(),
        };
        match &self.token {
            Some(t) => format!("http://{host}:{}/?token={t}", self.addr.port()),
            None => format!("http://{host}:{}/", self.addr.port()),
        }
    }

    /// Serves until `stop` is set; each connection on its own thread.
    pub fn serve(self, scene: Arc<Scene>, stop: Arc<AtomicBool>) {
        let clients = Arc::new(AtomicUsize::new(0));
        if self.listener.set_nonblocking(true).is_err() {
            log::error!("the listener cannot poll; stopping");
            return;
        }
        while !stop.load(Ordering::Relaxed) {
            match self.listener.accept() {
                Ok((stream, peer)) => {
                    let (scene, stop, clients) =
                        (Arc::clone(&scene), Arc::clone(&stop), Arc::clone(&clients));
                    let token = self.token.clone();
                    let max = self.max_clients;
                    let spawned = std::thread::Builder::new()
                        .name(format!("nerf-view {peer}"))
                        .spawn(move || {
                            connection(stream, peer, &scene, &stop, &clients, max, token)
                        });
                    if let Err(e) = spawned {
                        log::warn!("{peer}: no thread for it: {e}");
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_millis(20));
                }
                Err(e) => {
                    log::warn!("accept: {e}");
                    std::thread::sleep(Duration::from_millis(100));
                }
            }
        }
    }
}

/// Releases a client's place when its connection ends, however it ends.
struct Place<'a>(&'a AtomicUsize);

impl Drop for Place<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

fn connection(
    mut stream: TcpStream,
    peer: SocketAddr,
    scene: &Scene,
    stop: &AtomicBool,
    clients: &AtomicUsize,
    max_clients: usize,
    token: Option<String>,
) {
    let _ = stream.set_nonblocking(false);
    let head = match http::peek_head(&stream) {
        Ok(h) => h,
        Err(why) => {
            log::warn!("{peer}: {why}");
            http::respond(&mut stream, 400, "text/plain", why.as_bytes());
            return;
        }
    };
    match http::route(&head, token.as_deref()) {
        http::Route::Page => {
            http::respond(
                &mut stream,
                200,
                "text/html; charset=utf-8",
                http::PAGE.as_bytes(),
            );
        }
        http::Route::Error(status, why) => {
            log::info!("{peer}: {} {}: {status} {why}", head.method, head.path);
            http::respond(&mut stream, status, "text/plain", why.as_bytes());
        }
        http::Route::Socket => {
            if clients.fetch_add(1, Ordering::SeqCst) >= max_clients {
                clients.fetch_sub(1, Ordering::SeqCst);
                log::info!("{peer}: refused, {max_clients} pages are already open");
                let why = format!("{max_clients} pages are already open: close one and reload");
                http::respond(&mut stream, 503, "text/plain", why.as_bytes());
                return;
            }
            let _place = Place(clients);
            session::run(stream, peer, scene, stop);
        }
    }
}
