//! The policy server as the actor's worker sees it: over the session's Act stream, or, in the
//! embedded mode, the learner's Act handler called in-process.

use std::sync::Arc;
use std::time::Duration;

use etmapg_common::policy::{ActRequest, ActResponse, PolicyClient};
use etmapg_proto as proto;
use etmapg_proto::policy_service_client::PolicyServiceClient;
use etmapg_proto::wire::act_request_to_wire;
use tokio::runtime::Runtime;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;

use crate::client::Authed;

use crate::control::ActorControl;

/// A policy server in the actor's own process: the embedded mode passes the learner's Act
/// handler (`learner::service::act`) so that its per-step requests skip HTTP/2 and protobuf;
/// everything else still goes over the channel.
#[derive(Clone)]
pub struct LocalAct(pub Arc<LocalActFn>);

type LocalActFn = dyn Fn(u64, &ActRequest) -> Result<ActResponse, tonic::Status> + Send + Sync;

impl std::fmt::Debug for LocalAct {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("LocalAct")
    }
}

/// The policy server over the Act stream, called from the rollout thread. A request the learner
/// refuses with RESOURCE_EXHAUSTED (its policy server's queue is full) is sent again on a new
/// stream after a pause, until the deadline.
pub(crate) struct RemotePolicy<'a> {
    pub(crate) runtime: &'a Runtime,
    pub(crate) client: PolicyServiceClient<Authed>,
    pub(crate) session: u64,
    pub(crate) requests: mpsc::Sender<proto::ActRequest>,
    pub(crate) responses: tonic::Streaming<proto::ActResponse>,
    pub(crate) timeout: Duration,
    /// Set when the learner closed the session.
    pub(crate) closed: bool,
    pub(crate) control: ActorControl,
}

/// Opens an Act stream on `client`: its request sender and its answers.
pub(crate) async fn open_act_stream(
    client: &mut PolicyServiceClient<Authed>,
) -> Result<
    (
        mpsc::Sender<proto::ActRequest>,
        tonic::Streaming<proto::ActResponse>,
    ),
    tonic::Status,
> {
    let (requests, request_rx) = mpsc::channel(1);
    let responses = client
        .act(ReceiverStream::new(request_rx))
        .await?
        .into_inner();
    Ok((requests, responses))
}

/// The first pause before a refused request is sent again; it doubles up to 1 s.
const EXHAUSTED_PAUSE: Duration = Duration::from_millis(5);

impl PolicyClient for RemotePolicy<'_> {
    fn act(&mut self, request: &ActRequest) -> anyhow::Result<ActResponse> {
        anyhow::ensure!(!self.control.killed(), "killed");
        let wire = act_request_to_wire(self.session, request);
        let timeout = self.timeout;
        let Self {
            client,
            requests,
            responses,
            ..
        } = self;
        let answer = self.runtime.block_on(async move {
            tokio::time::timeout(timeout, async {
                let mut pause = EXHAUSTED_PAUSE;
                loop {
                    requests
                        .send(wire.clone())
                        .await
                        .map_err(|_| tonic::Status::unavailable("the Act stream closed"))?;
                    match responses.message().await {
                        Err(status) if status.code() == tonic::Code::ResourceExhausted => {
                            tokio::time::sleep(pause).await;
                            pause = (pause * 2).min(Duration::from_secs(1));
                            (*requests, *responses) = open_act_stream(client).await?;
                        }
                        answer => return answer,
                    }
                }
            })
            .await
        });
        match answer {
            Ok(Ok(Some(response))) => Ok(response.into()),
            Ok(Ok(None)) => anyhow::bail!("the Act stream ended"),
            Ok(Err(status)) => {
                self.closed = status.code() == tonic::Code::FailedPrecondition;
                anyhow::bail!("Act: {}", status.message())
            }
            Err(_) => anyhow::bail!("Act: no answer within {timeout:?}"),
        }
    }
}

/// A session's policy server: over the Act stream or in-process.
pub(crate) trait SessionPolicy {
    fn as_client(&mut self) -> &mut dyn PolicyClient;
    /// Whether the learner closed the session.
    fn closed(&self) -> bool;
}

impl SessionPolicy for RemotePolicy<'_> {
    fn as_client(&mut self) -> &mut dyn PolicyClient {
        self
    }

    fn closed(&self) -> bool {
        self.closed
    }
}

/// The learner's Act handler called directly (the embedded mode).
pub(crate) struct InProcessPolicy {
    pub(crate) act: LocalAct,
    pub(crate) session: u64,
    pub(crate) closed: bool,
    pub(crate) control: ActorControl,
}

impl PolicyClient for InProcessPolicy {
    fn act(&mut self, request: &ActRequest) -> anyhow::Result<ActResponse> {
        anyhow::ensure!(!self.control.killed(), "killed");
        (self.act.0)(self.session, request).map_err(|status| {
            self.closed = status.code() == tonic::Code::FailedPrecondition;
            anyhow::anyhow!("Act: {}", status.message())
        })
    }
}

impl SessionPolicy for InProcessPolicy {
    fn as_client(&mut self) -> &mut dyn PolicyClient {
        self
    }

    fn closed(&self) -> bool {
        self.closed
    }
}
