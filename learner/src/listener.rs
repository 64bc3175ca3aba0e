//! The learner's TCP listener, bounded: at most `max_connections` open at once (a connection over
//! the limit is closed as soon as it is accepted, so descriptors stay free for checkpoints and
//! run files), and a connection that has not sent its first bytes (the HTTP/2 preface) within
//! `handshake_timeout` is closed. Accept errors (out of descriptors) back off instead of spinning.

use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore, mpsc};
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::server::{Connected, TcpConnectInfo};

/// Accepted connections, each holding its place under the limit until it closes; and the task
/// that accepts them, which owns the listener and ends (closing it) when the stream is dropped.
pub fn bounded(
    listener: TcpListener,
    max_connections: usize,
    handshake_timeout: Duration,
) -> (
    ReceiverStream<io::Result<Bounded>>,
    tokio::task::JoinHandle<()>,
) {
    let (tx, rx) = mpsc::channel(16);
    let places = Arc::new(Semaphore::new(max_connections));
    let acceptor = tokio::spawn(async move {
        loop {
            let accepted = tokio::select! {
                accepted = listener.accept() => accepted,
                () = tx.closed() => return,
            };
            let stream = match accepted {
                Ok((stream, _)) => stream,
                Err(err) => {
                    tracing::warn!("accepting a connection: {err}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            };
            let Ok(place) = places.clone().try_acquire_owned() else {
                tracing::warn!(max_connections, "refused a connection: the learner is full");
                drop(stream);
                continue;
            };
            let _ = stream.set_nodelay(true);
            let connection = Bounded {
                stream,
                _place: place,
                handshake: Some(Box::pin(tokio::time::sleep(handshake_timeout))),
            };
            if tx.send(Ok(connection)).await.is_err() {
                return;
            }
        }
    });
    (ReceiverStream::new(rx), acceptor)
}

/// One accepted connection under the limit.
pub struct Bounded {
    stream: TcpStream,
    _place: OwnedSemaphorePermit,
    /// Until the first bytes arrive: the deadline for them.
    handshake: Option<Pin<Box<tokio::time::Sleep>>>,
}

impl Connected for Bounded {
    type ConnectInfo = TcpConnectInfo;

    fn connect_info(&self) -> Self::ConnectInfo {
        self.stream.connect_info()
    }
}

impl AsyncRead for Bounded {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        let read = Pin::new(&mut self.stream).poll_read(cx, buf);
        if self.handshake.is_some() {
            match &read {
                Poll::Ready(Ok(())) if buf.filled().len() > before => self.handshake = None,
                Poll::Pending => {
                    let deadline = self.handshake.as_mut().expect("checked");
                    if deadline.as_mut().poll(cx).is_ready() {
                        return Poll::Ready(Err(io::Error::new(
                            io::ErrorKind::TimedOut,
                            "no HTTP/2 preface within the handshake timeout",
                        )));
                    }
                }
                _ => {}
            }
        }
        read
    }
}

impl AsyncWrite for Bounded {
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
