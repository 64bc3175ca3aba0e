//! How the parts reach each other: a channel to a learner URL over TCP, or an in-process pipe
//! (the embedded mode: the same gRPC services and clients, no socket), and the token check on
//! both sides.

use std::io;
use std::pin::Pin;
use std::task::{Context, Poll};

use hyper_util::rt::TokioIo;
use tokio::io::{AsyncRead, AsyncWrite, DuplexStream, ReadBuf};
use tokio::sync::mpsc;
use tokio_stream::wrappers::UnboundedReceiverStream;
use tonic::metadata::MetadataValue;
use tonic::service::Interceptor;
use tonic::transport::{Channel, Endpoint};
use tonic::{Request, Status};

/// The server side of the token check: with a token, a request without
/// `authorization: Bearer <token>` is UNAUTHENTICATED.
#[derive(Clone, Default)]
pub struct Auth {
    expected: Option<String>,
}

/// The shortest token a learner accepts.
pub const MIN_TOKEN_LEN: usize = 16;
/// The placeholder of `deploy/etmapg.env.example`, which a learner refuses as a token.
pub const EXAMPLE_TOKEN: &str = "replace-with-a-long-random-secret";

/// Why `token` cannot protect a learner, if it cannot: empty or blank, shorter than
/// [`MIN_TOKEN_LEN`], the example's placeholder, or not printable ASCII without spaces.
pub fn check_token(token: &str) -> Result<(), String> {
    if token.trim().is_empty() {
        return Err("the token is empty or blank".into());
    }
    if token == EXAMPLE_TOKEN {
        return Err("the token is the example's placeholder: generate a random one".into());
    }
    if !token.bytes().all(|b| b.is_ascii_graphic()) {
        return Err("the token must be printable ASCII without spaces".into());
    }
    if token.len() < MIN_TOKEN_LEN {
        return Err(format!(
            "the token has {} characters, at least {MIN_TOKEN_LEN} are needed",
            token.len()
        ));
    }
    Ok(())
}

impl Auth {
    /// The check for `token` (`None`: no check), refused if [`check_token`] refuses it.
    pub fn new(token: Option<&str>) -> anyhow::Result<Self> {
        if let Some(token) = token {
            check_token(token).map_err(anyhow::Error::msg)?;
        }
        Ok(Self {
            expected: token.map(|t| format!("Bearer {t}")),
        })
    }
}

impl Interceptor for Auth {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        let Some(expected) = &self.expected else {
            return Ok(request);
        };
        match request.metadata().get("authorization") {
            Some(value) if constant_time_eq(value.as_bytes(), expected.as_bytes()) => Ok(request),
            Some(_) => Err(Status::unauthenticated("wrong token")),
            None => Err(Status::unauthenticated(
                "this learner needs a token: authorization: Bearer <token>",
            )),
        }
    }
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The client side: adds the token, if any, to every request.
#[derive(Clone, Default)]
pub struct ClientAuth {
    header: Option<MetadataValue<tonic::metadata::Ascii>>,
}

impl ClientAuth {
    /// Refuses a token that cannot travel in a header.
    pub fn new(token: Option<&str>) -> anyhow::Result<Self> {
        let header = token
            .map(|t| {
                format!("Bearer {t}")
                    .parse()
                    .map_err(|_| anyhow::anyhow!("the token must be printable ASCII"))
            })
            .transpose()?;
        Ok(Self { header })
    }
}

impl Interceptor for ClientAuth {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        if let Some(header) = &self.header {
            request
                .metadata_mut()
                .insert("authorization", header.clone());
        }
        Ok(request)
    }
}

/// A channel to the learner at `url` (`http://host:port`), connecting on first use and
/// reconnecting whenever the connection drops.
pub fn connect(url: &str) -> anyhow::Result<Channel> {
    let endpoint = Endpoint::from_shared(url.to_string())
        .map_err(|err| anyhow::anyhow!("invalid learner URL {url:?}: {err}"))?
        .connect_timeout(std::time::Duration::from_secs(5))
        .tcp_nodelay(true)
        .http2_keep_alive_interval(std::time::Duration::from_secs(10))
        .keep_alive_timeout(std::time::Duration::from_secs(20))
        .keep_alive_while_idle(true);
    Ok(endpoint.connect_lazy())
}

/// An in-process transport: each connection a client makes is a fresh in-memory pipe whose
/// other end the server accepts from `incoming`.
pub struct InProcess {
    pub connector: InProcessConnector,
    pub incoming: UnboundedReceiverStream<Result<Pipe, io::Error>>,
}

/// Opens in-process channels to the server of an [`InProcess`] transport.
#[derive(Clone)]
pub struct InProcessConnector(mpsc::UnboundedSender<Result<Pipe, io::Error>>);

impl InProcessConnector {
    /// A channel to the in-process server (call it within the runtime that will drive it).
    pub fn channel(&self) -> Channel {
        let tx = self.0.clone();
        let connector = tower::service_fn(move |_: tonic::transport::Uri| {
            let tx = tx.clone();
            async move {
                let (client, server) = tokio::io::duplex(1 << 20);
                tx.send(Ok(Pipe(server)))
                    .map_err(|_| io::Error::new(io::ErrorKind::ConnectionRefused, "server gone"))?;
                Ok::<_, io::Error>(TokioIo::new(client))
            }
        });
        Endpoint::from_static("http://in-process.invalid").connect_with_connector_lazy(connector)
    }
}

pub fn in_process() -> InProcess {
    let (tx, rx) = mpsc::unbounded_channel();
    InProcess {
        connector: InProcessConnector(tx),
        incoming: UnboundedReceiverStream::new(rx),
    }
}

/// The server end of an in-process connection.
pub struct Pipe(DuplexStream);

impl tonic::transport::server::Connected for Pipe {
    type ConnectInfo = ();

    fn connect_info(&self) -> Self::ConnectInfo {}
}

impl AsyncRead for Pipe {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.0).poll_read(cx, buf)
    }
}

impl AsyncWrite for Pipe {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.0).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.0).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.0).poll_shutdown(cx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weak_tokens_are_refused() {
        for (token, why) in [
            ("", "empty or blank"),
            ("   ", "empty or blank"),
            (EXAMPLE_TOKEN, "placeholder"),
            ("x", "1 characters, at least 16"),
            ("fifteen-chars-x", "15 characters"),
            ("sixteen chars ok", "printable ASCII without spaces"),
        ] {
            let err = check_token(token).expect_err(token);
            assert!(err.contains(why), "{token:?}: {err}");
            assert!(Auth::new(Some(token)).is_err());
        }
        check_token("sixteen-chars-ok").expect("16 printable characters");
        assert!(Auth::new(None).is_ok(), "no token: no check");
    }
}
