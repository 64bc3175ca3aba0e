//! A learner listening on TCP: the hub, its scheduler thread and the gRPC server, started and
//! stopped together. The `learner` binary and the integration tests both use this.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use etmapg_proto::transport::Auth;
use tokio::net::TcpListener;
use tokio::sync::oneshot;

use crate::hub::{Hub, HubOptions};
use crate::service;

/// How a learner serves its connections.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// Health answers without the token (for an orchestrator's probes).
    pub open_health: bool,
    /// Connections open at once; one over is closed at accept.
    pub max_connections: usize,
    /// A connection that sends nothing for this long after it opened is closed.
    pub handshake_timeout: Duration,
    /// Act requests waiting for the policy server's thread at most; one more is refused with
    /// RESOURCE_EXHAUSTED.
    pub act_queue: usize,
}

impl Default for ServeOptions {
    fn default() -> Self {
        Self {
            open_health: false,
            max_connections: 512,
            handshake_timeout: Duration::from_secs(10),
            act_queue: crate::inference::DEFAULT_QUEUE,
        }
    }
}

/// A socket listening on `listen` (port 0 picks a free port; `local_addr` tells which).
pub async fn bind(listen: SocketAddr) -> anyhow::Result<TcpListener> {
    TcpListener::bind(listen)
        .await
        .with_context(|| format!("cannot listen on {listen}"))
}

/// A learner served on `listener` until `shutdown` resolves; then the run in progress
/// checkpoints (it resumes when a learner opens the same data directory again) and open streams
/// get `grace` to end.
pub async fn run(
    listener: TcpListener,
    options: HubOptions,
    token: Option<&str>,
    serve: ServeOptions,
    shutdown: impl std::future::Future<Output = ()>,
    grace: Duration,
) -> anyhow::Result<()> {
    let server = LearnerServer::serve_on(listener, options, token, serve).await?;
    shutdown.await;
    tracing::info!("shutting down: checkpointing the run in progress");
    server.stop(grace).await
}

/// A running learner.
pub struct LearnerServer {
    addr: SocketAddr,
    hub: Arc<Hub>,
    scheduler: std::thread::JoinHandle<()>,
    stop_serving: oneshot::Sender<()>,
    server: tokio::task::JoinHandle<Result<(), tonic::transport::Error>>,
    /// Owns the listening socket.
    acceptor: tokio::task::JoinHandle<()>,
}

impl LearnerServer {
    /// Opens the hub over `options.data` (resuming what was running) and serves on `listen`
    /// (port 0 picks a free port).
    pub async fn start(
        options: HubOptions,
        listen: SocketAddr,
        token: Option<&str>,
    ) -> anyhow::Result<Self> {
        Self::serve(options, listen, token, ServeOptions::default()).await
    }

    /// [`Self::start`], served as `serve` says. Health says NOT_SERVING once the scheduler is
    /// gone while the learner still serves.
    pub async fn serve(
        options: HubOptions,
        listen: SocketAddr,
        token: Option<&str>,
        serve: ServeOptions,
    ) -> anyhow::Result<Self> {
        Self::serve_on(bind(listen).await?, options, token, serve).await
    }

    /// [`Self::serve`] on a socket already bound.
    pub async fn serve_on(
        listener: TcpListener,
        options: HubOptions,
        token: Option<&str>,
        serve: ServeOptions,
    ) -> anyhow::Result<Self> {
        Self::serve_scheduled(
            listener,
            options,
            token,
            serve,
            crate::driver::run_scheduler,
        )
        .await
    }

    /// [`Self::serve_on`] with `schedule` as the scheduler thread's work (the learner's is
    /// [`crate::driver::run_scheduler`]; a test passes one that fails).
    pub async fn serve_scheduled(
        listener: TcpListener,
        options: HubOptions,
        token: Option<&str>,
        serve: ServeOptions,
        schedule: impl FnOnce(&Arc<Hub>) + Send + 'static,
    ) -> anyhow::Result<Self> {
        let auth = Auth::new(token)?;
        let hub = Hub::open(options)?;
        let addr = listener.local_addr()?;
        let (incoming, acceptor) =
            crate::listener::bounded(listener, serve.max_connections, serve.handshake_timeout);
        let (stop_serving, stopped) = oneshot::channel::<()>();
        let (router, health) =
            service::router(hub.clone(), auth, serve.open_health, serve.act_queue)?;
        let server = tokio::spawn(router.serve_with_incoming_shutdown(incoming, async {
            let _ = stopped.await;
        }));
        let scheduler = {
            let hub = hub.clone();
            let runtime = tokio::runtime::Handle::current();
            std::thread::Builder::new()
                .name("scheduler".into())
                .spawn(move || {
                    let ended =
                        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| schedule(&hub)));
                    if !hub.is_shutting_down() {
                        tracing::error!("the scheduler stopped: no experiment will run");
                        runtime.block_on(
                            health.set_service_status("", tonic_health::ServingStatus::NotServing),
                        );
                    }
                    if let Err(panic) = ended {
                        std::panic::resume_unwind(panic);
                    }
                })?
        };
        Ok(Self {
            addr,
            hub,
            scheduler,
            stop_serving,
            server,
            acceptor,
        })
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// `http://ADDR`, what actors and clients connect to.
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    pub fn hub(&self) -> &Arc<Hub> {
        &self.hub
    }

    /// Stops: the run in progress checkpoints (and stays `running`, to resume on restart), then
    /// the server closes its connections, waiting at most `grace` for open streams.
    pub async fn stop(self, grace: Duration) -> anyhow::Result<()> {
        self.hub.shutdown();
        let scheduler = self.scheduler;
        tokio::task::spawn_blocking(move || scheduler.join())
            .await?
            .map_err(|_| anyhow::anyhow!("the scheduler panicked"))?;
        let _ = self.stop_serving.send(());
        let mut server = self.server;
        if tokio::time::timeout(grace, &mut server).await.is_err() {
            server.abort();
        }
        // The port is free when `stop` returns: a learner can listen on it again at once.
        self.acceptor.abort();
        let _ = self.acceptor.await;
        Ok(())
    }
}
