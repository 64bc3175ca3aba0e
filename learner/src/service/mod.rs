//! The learner's gRPC services over the hub, one file each: `experiments` for clients;
//! `actors`: assignments, weights and trajectory uploads; `policy`: the policy server's Act
//! stream. With health and reflection they make one router, every service behind the token
//! check.

use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use etmapg_proto::transport::Auth;
use etmapg_proto::{self as proto};
use tokio_stream::Stream;
use tonic::Status;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::server::Router;

use crate::hub::Hub;
use crate::inference::Inference;

/// The largest message the learner decodes (one rollout part, or one Act request).
pub const MAX_MESSAGE_BYTES: usize = 16 << 20;
/// The most float values one uploaded rollout may hold (about 256 MiB of observations).
pub const MAX_ROLLOUT_VALUES: usize = 64 << 20;

type Stream_<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send + 'static>>;

/// All of the learner's services on one router, behind `auth`; with `open_health`, the health
/// service answers without the token (for an orchestrator's probes). Act requests wait for the
/// policy server's thread in a queue of `act_queue`. The reporter sets what health says.
pub fn router(
    hub: Arc<Hub>,
    auth: Auth,
    open_health: bool,
    act_queue: usize,
) -> anyhow::Result<(Router, tonic_health::server::HealthReporter)> {
    let (reporter, health) = tonic_health::server::health_reporter();
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let experiments =
        proto::experiment_service_server::ExperimentServiceServer::new(Experiments(hub.clone()))
            .max_decoding_message_size(MAX_MESSAGE_BYTES);
    let actors = proto::actor_service_server::ActorServiceServer::new(Actors(hub.clone()))
        .max_decoding_message_size(MAX_MESSAGE_BYTES);
    let inference = Inference::start(act_queue)?;
    let policy = proto::policy_service_server::PolicyServiceServer::new(Policy(hub, inference))
        .max_decoding_message_size(MAX_MESSAGE_BYTES);
    let health = InterceptedService::new(
        health,
        if open_health {
            Auth::default()
        } else {
            auth.clone()
        },
    );
    let router = tonic::transport::Server::builder()
        .http2_keepalive_interval(Some(Duration::from_secs(10)))
        .http2_keepalive_timeout(Some(Duration::from_secs(20)))
        .add_service(health)
        .add_service(InterceptedService::new(reflection, auth.clone()))
        .add_service(InterceptedService::new(experiments, auth.clone()))
        .add_service(InterceptedService::new(actors, auth.clone()))
        .add_service(InterceptedService::new(policy, auth));
    Ok((router, reporter))
}

mod actors;
mod experiments;
mod policy;

use actors::Actors;
use experiments::Experiments;
use policy::Policy;
pub use policy::act;
pub(crate) use policy::{answer_all, session_run};
