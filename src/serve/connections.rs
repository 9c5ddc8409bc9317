//! Bounds on client connections, so idle or stalling peers cannot starve the others: at most
//! `max_connections` open at once (more are closed at accept and counted), and a connection
//! from which no byte arrives for `idle_timeout` is closed. Healthy idle gRPC channels are not
//! affected: the server's HTTP/2 keep-alive pings make their clients answer well within it.

use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::TcpStream;
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tokio::time::{Instant, Sleep};
use tonic::transport::server::{Connected, TcpConnectInfo};

use super::metrics as m;

/// Connection bounds.
#[derive(Debug, Clone, Copy)]
pub struct ConnectionLimits {
    /// Most connections open at once.
    pub max_connections: usize,
    /// A connection that sends nothing for this long is closed.
    pub idle_timeout: Duration,
}

/// Admits accepted sockets under [`ConnectionLimits`].
#[derive(Debug, Clone)]
pub struct Admission {
    slots: Arc<Semaphore>,
    limits: ConnectionLimits,
}

impl Admission {
    /// An admission gate with `limits`.
    pub fn new(limits: ConnectionLimits) -> Self {
        Self {
            slots: Arc::new(Semaphore::new(limits.max_connections.max(1))),
            limits,
        }
    }

    /// Wraps `stream` if a slot is free; `None` (the socket is dropped, i.e. closed) otherwise.
    pub fn admit(&self, stream: TcpStream) -> Option<GuardedStream> {
        match self.slots.clone().try_acquire_owned() {
            Ok(slot) => {
                ::metrics::gauge!(m::OPEN_CONNECTIONS).increment(1.0);
                Some(GuardedStream {
                    inner: stream,
                    _slot: slot,
                    idle_timeout: self.limits.idle_timeout,
                    idle: Box::pin(tokio::time::sleep(self.limits.idle_timeout)),
                })
            }
            Err(_) => {
                ::metrics::counter!(m::CONNECTIONS_CLOSED, "reason" => "max_connections")
                    .increment(1);
                tracing::warn!(peer = ?stream.peer_addr().ok(), limit = self.limits.max_connections, "connection refused: too many open connections");
                None
            }
        }
    }
}

/// An admitted client socket: holds its slot until closed, and fails reads once the peer has
/// been silent for the idle timeout.
pub struct GuardedStream {
    inner: TcpStream,
    _slot: OwnedSemaphorePermit,
    idle_timeout: Duration,
    idle: Pin<Box<Sleep>>,
}

impl Drop for GuardedStream {
    fn drop(&mut self) {
        ::metrics::gauge!(m::OPEN_CONNECTIONS).decrement(1.0);
    }
}

impl AsyncRead for GuardedStream {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        let before = buf.filled().len();
        match Pin::new(&mut this.inner).poll_read(cx, buf) {
            Poll::Ready(Ok(())) => {
                if buf.filled().len() > before {
                    let next = Instant::now() + this.idle_timeout;
                    this.idle.as_mut().reset(next);
                }
                Poll::Ready(Ok(()))
            }
            Poll::Pending => match this.idle.as_mut().poll(cx) {
                Poll::Ready(()) => {
                    ::metrics::counter!(m::CONNECTIONS_CLOSED, "reason" => "idle").increment(1);
                    Poll::Ready(Err(io::Error::new(
                        io::ErrorKind::TimedOut,
                        format!("no bytes from the client for {:?}", this.idle_timeout),
                    )))
                }
                Poll::Pending => Poll::Pending,
            },
            other => other,
        }
    }
}

impl AsyncWrite for GuardedStream {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().inner).poll_write(cx, buf)
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().inner).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }
}

impl Connected for GuardedStream {
    type ConnectInfo = TcpConnectInfo;

    fn connect_info(&self) -> Self::ConnectInfo {
        self.inner.connect_info()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    #[tokio::test]
    async fn a_silent_peer_times_out_and_slots_are_bounded() {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let addr = listener.local_addr().expect("addr");
        let admission = Admission::new(ConnectionLimits {
            max_connections: 1,
            idle_timeout: Duration::from_millis(200),
        });
        let mut talker = TcpStream::connect(addr).await.expect("connect");
        let (accepted, _) = listener.accept().await.expect("accept");
        let mut guarded = admission
            .admit(accepted)
            .expect("first connection admitted");
        let _second = TcpStream::connect(addr).await.expect("connect");
        let (extra, _) = listener.accept().await.expect("accept");
        assert!(
            admission.admit(extra).is_none(),
            "the second connection is over the limit"
        );

        // Bytes within the timeout are read; then silence fails the read.
        talker.write_all(b"hi").await.expect("write");
        let mut buf = [0u8; 2];
        guarded.read_exact(&mut buf).await.expect("read");
        assert_eq!(&buf, b"hi");
        let started = std::time::Instant::now();
        let error = guarded
            .read(&mut buf)
            .await
            .expect_err("the idle timeout ends the read");
        assert_eq!(error.kind(), io::ErrorKind::TimedOut);
        assert!(started.elapsed() >= Duration::from_millis(150));
        drop(guarded);
        let _third = TcpStream::connect(addr).await.expect("connect");
        let (again, _) = listener.accept().await.expect("accept");
        assert!(
            admission.admit(again).is_some(),
            "a closed connection frees its slot"
        );
    }
}
