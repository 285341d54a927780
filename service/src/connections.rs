//! What the servers and clients share about connections: HTTP/2 keep-alive, so
//! that a peer that hangs without closing its connection (SIGSTOP, a crashed host, a
//! partition) is dropped, and a count of the TCP connections accepted and open.

use std::io;
use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Duration;

use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio_stream::{Stream, StreamExt};
use tonic::transport::server::{Connected, TcpConnectInfo, TcpIncoming};

/// How long a connection may be silent before a ping is sent, on both ends.
pub const KEEP_ALIVE_INTERVAL: Duration = Duration::from_secs(10);
/// How long a ping may go unanswered before the connection is closed: a peer that hangs is
/// dropped within `KEEP_ALIVE_INTERVAL + KEEP_ALIVE_TIMEOUT` (20 s).
pub const KEEP_ALIVE_TIMEOUT: Duration = Duration::from_secs(10);

/// A gRPC server builder that pings silent peers and closes the connections of those that do
/// not answer, so that streams to peers that are gone do not hold the server's resources.
pub fn server_builder() -> tonic::transport::Server {
    tonic::transport::Server::builder()
        .http2_keepalive_interval(Some(KEEP_ALIVE_INTERVAL))
        .http2_keepalive_timeout(Some(KEEP_ALIVE_TIMEOUT))
}

/// Counts a server's TCP connections (`connections_total` accepted, `open_connections` now).
#[derive(Clone, Debug, Default)]
pub struct Connections {
    accepted: Counter,
    open: Gauge,
}

impl Connections {
    /// Adds the two metrics to `registry` (under its prefix).
    pub fn register(&self, registry: &mut Registry) {
        registry.register(
            "connections",
            "TCP connections accepted",
            self.accepted.clone(),
        );
        registry.register(
            "open_connections",
            "TCP connections open now (a hung peer's is closed by keep-alive)",
            self.open.clone(),
        );
    }

    pub fn accepted(&self) -> u64 {
        self.accepted.get()
    }

    pub fn open(&self) -> i64 {
        self.open.get()
    }

    /// The connections `listener` accepts (with TCP_NODELAY), each counted while it is open.
    pub fn incoming(
        &self,
        listener: TcpListener,
    ) -> impl Stream<Item = io::Result<CountedStream>> + use<> {
        let counts = self.clone();
        TcpIncoming::from(listener)
            .with_nodelay(Some(true))
            .map(move |accepted| {
                accepted.map(|stream| {
                    counts.accepted.inc();
                    counts.open.inc();
                    CountedStream {
                        stream,
                        open: counts.open.clone(),
                    }
                })
            })
    }
}

/// A TCP connection that counts itself out of `open_connections` when it is dropped.
pub struct CountedStream {
    stream: TcpStream,
    open: Gauge,
}

impl Drop for CountedStream {
    fn drop(&mut self) {
        self.open.dec();
    }
}

impl Connected for CountedStream {
    type ConnectInfo = TcpConnectInfo;

    fn connect_info(&self) -> Self::ConnectInfo {
        self.stream.connect_info()
    }
}

impl AsyncRead for CountedStream {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_read(cx, buf)
    }
}

impl AsyncWrite for CountedStream {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn connections_are_counted_in_and_out() {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let counts = Connections::default();
        let mut incoming = Box::pin(counts.incoming(listener));
        let client = TcpStream::connect(addr).await.unwrap();
        let server_side = incoming.next().await.unwrap().unwrap();
        assert_eq!((counts.accepted(), counts.open()), (1, 1));
        let second = TcpStream::connect(addr).await.unwrap();
        let other = incoming.next().await.unwrap().unwrap();
        assert_eq!((counts.accepted(), counts.open()), (2, 2));
        drop(server_side);
        assert_eq!((counts.accepted(), counts.open()), (2, 1));
        drop((other, client, second));
        assert_eq!((counts.accepted(), counts.open()), (2, 0));
        let mut registry = Registry::with_prefix("x");
        counts.register(&mut registry);
        let mut text = String::new();
        prometheus_client::encoding::text::encode(&mut text, &registry).unwrap();
        assert!(text.contains("x_connections_total 2"), "{text}");
        assert!(text.contains("x_open_connections 0"), "{text}");
    }
}
