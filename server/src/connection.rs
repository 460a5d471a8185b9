//! An accepted connection ([`Io`]) and the handle that cuts it ([`Connection`]): what the
//! accept loop ([`crate::serve`]) wraps every socket in, and what a stream
//! ([`crate::service`]) reads from its request to end the whole connection of a client
//! that reads nothing. The connections' budget ([`Gate`]: how many at a time, and from one
//! peer address) is held by each [`Io`] as a [`Slot`], given back when it closes.

use std::collections::{HashMap, VecDeque};
use std::net::IpAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, Weak};

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

#[derive(Debug)]
struct Socket {
    tcp: std::net::TcpStream,
    /// Whether a request of the connection passed the stream's checks (its token).
    greeted: AtomicBool,
    /// Whether the client has sent anything (its TLS ClientHello or HTTP/2 preface).
    spoke: AtomicBool,
}

/// A connection the server can cut: a second handle on its socket, so that a stream whose
/// client reads nothing can end the whole connection (hyper would otherwise keep its
/// undelivered answers as long as the client keeps the connection open), and so that one
/// that never makes a request is closed after `--handshake-timeout-s`.
#[derive(Clone, Debug)]
pub struct Connection(Arc<Socket>);

impl Connection {
    /// Shuts the socket down both ways: the connection's reads and writes fail, hyper drops
    /// it and every stream on it.
    pub fn cut(&self) {
        let _ = self.0.tcp.shutdown(std::net::Shutdown::Both);
    }

    /// Marks the connection as having made a request (it is past its handshake).
    pub fn greet(&self) {
        self.0.greeted.store(true, Ordering::Relaxed);
    }

    /// Whether it made a request.
    pub fn greeted(&self) -> bool {
        self.0.greeted.load(Ordering::Relaxed)
    }

    /// The peer's address (None if the socket cannot tell).
    pub fn peer(&self) -> Option<IpAddr> {
        self.0.tcp.peer_addr().ok().map(|a| a.ip())
    }

    /// Whether its client has sent anything yet.
    pub fn spoke(&self) -> bool {
        self.0.spoke.load(Ordering::Relaxed)
    }

    /// A handle that does not keep the socket open (the handshake's watchdog holds one).
    pub fn downgrade(&self) -> WeakConnection {
        WeakConnection(Arc::downgrade(&self.0))
    }

    /// The connection of a request (its extensions, as tonic fills them), if it came through
    /// [`Io`].
    pub fn of(ext: &tonic::Extensions) -> Option<Connection> {
        ext.get::<Connection>().cloned().or_else(|| {
            ext.get::<tonic::transport::server::TlsConnectInfo<Connection>>()
                .map(|t| t.get_ref().clone())
        })
    }
}

/// A [`Connection`] that does not keep its socket open.
#[derive(Clone, Debug)]
pub struct WeakConnection(Weak<Socket>);

impl WeakConnection {
    /// The connection, if it is still open.
    pub fn upgrade(&self) -> Option<Connection> {
        self.0.upgrade().map(Connection)
    }
}

/// The connections' budget: at most `cap` open at a time, and at most `per_peer` from one
/// peer address (`--max-connections`, `--max-connections-per-peer`). When the server's
/// budget is reached, a new connection takes the place of the oldest one that has sent
/// nothing yet, else of the oldest that has made no request (still in its handshake: the
/// likeliest to be a flood's), which is closed; a connection is refused only when every
/// open one has made a request. A client that sends its handshake at once is thus never
/// closed by a flood of silent connections, however many arrive after it.
#[derive(Debug)]
pub struct Gate {
    open: Arc<Semaphore>,
    cap: usize,
    per_peer: usize,
    peers: Mutex<HashMap<IpAddr, usize>>,
    /// The connections admitted, oldest first, while they may still be in their handshake.
    pending: Mutex<VecDeque<WeakConnection>>,
    /// Connections admitted beyond the budget in place of one closed (see [`Gate::admit`]):
    /// (without a permit yet, with one taken over from a connection that closed since).
    overdraft: Mutex<(usize, usize)>,
}

/// Most connections admitted beyond `--max-connections` at a time, each in place of one
/// in its handshake that is being closed; a closing connection's permit passes to one of
/// them, so they count against the budget again as soon as the closed ones are gone.
pub const MAX_OVERDRAFT: usize = 16;

/// Why a connection was not admitted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refused {
    /// The server has its most connections open.
    Cap,
    /// This peer address has its most connections open.
    Peer,
}

impl Gate {
    /// A budget of `cap` connections, `per_peer` from one address.
    pub fn new(cap: usize, per_peer: usize) -> Arc<Gate> {
        Arc::new(Gate {
            open: Arc::new(Semaphore::new(cap)),
            cap,
            per_peer,
            peers: Mutex::new(HashMap::new()),
            pending: Mutex::new(VecDeque::new()),
            overdraft: Mutex::new((0, 0)),
        })
    }

    /// A place for a connection from `ip`, or why there is none.
    pub fn admit(self: &Arc<Self>, ip: IpAddr) -> Result<Slot, Refused> {
        let mut peers = self.peers.lock().unwrap_or_else(|p| p.into_inner());
        let n = peers.entry(ip).or_insert(0);
        if *n >= self.per_peer {
            return Err(Refused::Peer);
        }
        let permit = match Arc::clone(&self.open).try_acquire_owned() {
            Ok(p) => Some(p),
            Err(_) => {
                // The budget is reached: this one replaces the oldest still in its
                // handshake (it closes now, and its permit passes to this one when it is
                // gone); the reserve of descriptors covers the moment between.
                let mut od = self.overdraft.lock().unwrap_or_else(|p| p.into_inner());
                if od.0 >= MAX_OVERDRAFT || !self.evict_oldest_pending() {
                    return Err(Refused::Cap);
                }
                od.0 += 1;
                None
            }
        };
        *n += 1;
        Ok(Slot {
            permit,
            gate: Arc::clone(self),
            ip,
        })
    }

    /// Remembers an admitted connection until it makes its first request (see
    /// [`Gate::admit`]).
    pub fn pending(&self, c: &Connection) {
        let mut q = self.pending.lock().unwrap_or_else(|p| p.into_inner());
        // Forget those that closed or made a request (bounded by the budget).
        if q.len() >= self.cap {
            q.retain(|w| w.upgrade().is_some_and(|c| !c.greeted()));
        }
        q.push_back(c.downgrade());
    }

    /// Closes the oldest open connection that has sent nothing, else the oldest that has
    /// made no request; false if there is none.
    fn evict_oldest_pending(&self) -> bool {
        let mut q = self.pending.lock().unwrap_or_else(|p| p.into_inner());
        let waiting = |w: &WeakConnection| w.upgrade().filter(|c| !c.greeted());
        // Those at the front that closed or are past their handshake are forgotten (the
        // rest of the queue is pruned by `pending`), so that the front is the oldest still
        // waiting: the one to close when none is silent.
        while q.front().is_some_and(|w| waiting(w).is_none()) {
            q.pop_front();
        }
        let silent = q
            .iter()
            .position(|w| waiting(w).is_some_and(|c| !c.spoke()));
        let Some(c) = q.remove(silent.unwrap_or(0)).and_then(|w| waiting(&w)) else {
            return false;
        };
        c.cut();
        true
    }

    /// The most connections it admits at a time.
    pub fn cap(&self) -> usize {
        self.cap
    }

    /// Connections open now.
    pub fn open(&self) -> usize {
        let peers = self.peers.lock().unwrap_or_else(|p| p.into_inner());
        peers.values().sum()
    }
}

/// A connection's place in the [`Gate`], given back when it drops.
#[derive(Debug)]
pub struct Slot {
    permit: Option<OwnedSemaphorePermit>,
    gate: Arc<Gate>,
    ip: IpAddr,
}

impl Drop for Slot {
    fn drop(&mut self) {
        {
            let mut od = self
                .gate
                .overdraft
                .lock()
                .unwrap_or_else(|p| p.into_inner());
            match self.permit.take() {
                // A connection admitted beyond the budget takes this permit over.
                Some(p) if od.0 > 0 => {
                    od.0 -= 1;
                    od.1 += 1;
                    p.forget();
                }
                Some(p) => drop(p),
                // One beyond the budget: the permit it took over goes back, or it was
                // never backed.
                None if od.1 > 0 => {
                    od.1 -= 1;
                    self.gate.open.add_permits(1);
                }
                None => od.0 = od.0.saturating_sub(1),
            }
        }
        let mut peers = self.gate.peers.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(n) = peers.get_mut(&self.ip) {
            *n -= 1;
            if *n == 0 {
                peers.remove(&self.ip);
            }
        }
    }
}

/// An accepted connection: the socket, a [`Connection`] to cut it, and its place in the
/// connections' budget.
pub struct Io {
    inner: tokio::net::TcpStream,
    conn: Connection,
    _slot: Option<Slot>,
}

impl Io {
    /// The accepted socket `tcp` (no Nagle delay), with a second handle to cut it, holding
    /// `slot` until it closes.
    pub fn new(tcp: tokio::net::TcpStream, slot: Option<Slot>) -> std::io::Result<Io> {
        let _ = tcp.set_nodelay(true);
        let std = tcp.into_std()?;
        let second = std.try_clone()?;
        Ok(Io {
            inner: tokio::net::TcpStream::from_std(std)?,
            conn: Connection(Arc::new(Socket {
                tcp: second,
                greeted: AtomicBool::new(false),
                spoke: AtomicBool::new(false),
            })),
            _slot: slot,
        })
    }

    /// Its [`Connection`].
    pub fn connection(&self) -> &Connection {
        &self.conn
    }
}

impl Drop for Io {
    fn drop(&mut self) {
        // The second handle keeps the socket open: close it now, as dropping the socket
        // alone would.
        self.conn.cut();
    }
}

impl tonic::transport::server::Connected for Io {
    type ConnectInfo = Connection;
    fn connect_info(&self) -> Connection {
        self.conn.clone()
    }
}

impl tokio::io::AsyncRead for Io {
    fn poll_read(
        self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        let me = self.get_mut();
        let before = buf.filled().len();
        let r = std::pin::Pin::new(&mut me.inner).poll_read(cx, buf);
        if buf.filled().len() > before && !me.conn.spoke() {
            me.conn.0.spoke.store(true, Ordering::Relaxed);
        }
        r
    }
}

impl tokio::io::AsyncWrite for Io {
    fn poll_write(
        self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &[u8],
    ) -> std::task::Poll<std::io::Result<usize>> {
        std::pin::Pin::new(&mut self.get_mut().inner).poll_write(cx, buf)
    }
    fn poll_flush(
        self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.get_mut().inner).poll_flush(cx)
    }
    fn poll_shutdown(
        self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.get_mut().inner).poll_shutdown(cx)
    }
    fn poll_write_vectored(
        self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        bufs: &[std::io::IoSlice<'_>],
    ) -> std::task::Poll<std::io::Result<usize>> {
        std::pin::Pin::new(&mut self.get_mut().inner).poll_write_vectored(cx, bufs)
    }
    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }
}
