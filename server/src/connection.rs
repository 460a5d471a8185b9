//! An accepted connection ([`Io`]) and the handle that cuts it ([`Connection`]): what the
//! accept loop ([`crate::serve`]) wraps every socket in, and what a stream
//! ([`crate::service`]) reads from its request to end the whole connection of a client
//! that reads nothing.

use std::sync::Arc;

/// A connection the server can cut: a second handle on its socket, so that a stream whose
/// client reads nothing can end the whole connection (hyper would otherwise keep its
/// undelivered answers as long as the client keeps the connection open).
#[derive(Clone, Debug)]
pub struct Connection(Arc<std::net::TcpStream>);

impl Connection {
    /// Shuts the socket down both ways: the connection's reads and writes fail, hyper drops
    /// it and every stream on it.
    pub fn cut(&self) {
        let _ = self.0.shutdown(std::net::Shutdown::Both);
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

/// An accepted connection: the socket, and a [`Connection`] to cut it.
pub struct Io {
    inner: tokio::net::TcpStream,
    conn: Connection,
}

impl Io {
    /// The accepted socket `tcp` (no Nagle delay), with a second handle to cut it.
    pub fn new(tcp: tokio::net::TcpStream) -> std::io::Result<Io> {
        let _ = tcp.set_nodelay(true);
        let std = tcp.into_std()?;
        let second = std.try_clone()?;
        Ok(Io {
            inner: tokio::net::TcpStream::from_std(std)?,
            conn: Connection(Arc::new(second)),
        })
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
        std::pin::Pin::new(&mut self.get_mut().inner).poll_read(cx, buf)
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
