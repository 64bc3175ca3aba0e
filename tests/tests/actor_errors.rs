//! How an actor ends: what retrying cannot fix (a refused token, an assignment this build cannot
//! run) ends it at once with its reason, instead of a loop of registrations.

use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use etmapg_actor::{Actor, ActorError, ActorOptions};
use etmapg_proto::transport::{ClientAuth, connect};
use etmapg_proto::{self as proto, actor_service_server::ActorService};
use etmapg_tests::*;
use tonic::{Request, Response, Status, Streaming};

fn actor(url: &str, token: &str) -> Actor {
    let url = url.to_string();
    Actor::new(
        move || connect(&url),
        ClientAuth::new(Some(token)).expect("token"),
        ActorOptions {
            name: "errors".into(),
            backoff_max: Duration::from_millis(200),
            ..ActorOptions::default()
        },
    )
}

/// Runs `actor` until it ends by itself (within 20 s) and returns how it ended.
async fn run_to_end(actor: Actor) -> Result<(), ActorError> {
    tokio::time::timeout(
        Duration::from_secs(20),
        tokio::task::spawn_blocking(move || actor.run()),
    )
    .await
    .expect("the actor ends by itself")
    .expect("join")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_actor_with_a_refused_token_ends_with_the_reason() {
    let scratch = temp_dir("actor-token");
    let data = scratch.path().to_path_buf();
    let learner = start(&data, "127.0.0.1:0", Some(TOKEN)).await;
    let ended = run_to_end(actor(&learner.url(), "a-wrong-token-for-tests")).await;
    match ended {
        Err(ActorError::Refused { what, code, .. }) => {
            assert_eq!((what, code), ("the token", tonic::Code::Unauthenticated));
        }
        other => panic!("refused, got {other:?}"),
    }
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

/// A learner of another version, as far as the actor can tell: it assigns a config this build
/// does not read. (No such learner can run here, so this one is made for the test.)
struct OtherVersion {
    registrations: Arc<AtomicU32>,
}

#[tonic::async_trait]
impl ActorService for OtherVersion {
    async fn register(
        &self,
        _request: Request<proto::RegisterRequest>,
    ) -> Result<Response<proto::Assignment>, Status> {
        self.registrations.fetch_add(1, Ordering::SeqCst);
        Ok(Response::new(proto::Assignment {
            session_id: 1,
            experiment_id: "exp-0001".into(),
            config_toml: "[env]\nname = \"a_later_environment\"\n".into(),
            num_envs: 1,
            rollout_len: 8,
            ..Default::default()
        }))
    }

    type WatchWeightsStream =
        std::pin::Pin<Box<dyn tokio_stream::Stream<Item = Result<proto::Weights, Status>> + Send>>;

    async fn watch_weights(
        &self,
        _request: Request<proto::WatchWeightsRequest>,
    ) -> Result<Response<Self::WatchWeightsStream>, Status> {
        Err(Status::unimplemented("not in this test"))
    }

    async fn upload_trajectories(
        &self,
        _request: Request<Streaming<proto::RolloutPart>>,
    ) -> Result<Response<proto::UploadAck>, Status> {
        Err(Status::unimplemented("not in this test"))
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_assignment_this_build_cannot_run_ends_the_actor_after_one_registration() {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .expect("bind");
    let url = format!("http://{}", listener.local_addr().expect("addr"));
    let registrations = Arc::new(AtomicU32::new(0));
    let service = OtherVersion {
        registrations: registrations.clone(),
    };
    let server = tokio::spawn(
        tonic::transport::Server::builder()
            .add_service(proto::actor_service_server::ActorServiceServer::new(
                service,
            ))
            .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener)),
    );
    let ended = run_to_end(actor(&url, TOKEN)).await;
    match ended {
        Err(ActorError::Incompatible(err)) => {
            assert!(
                format!("{err:#}").contains("a_later_environment"),
                "{err:#}"
            );
        }
        other => panic!("incompatible, got {other:?}"),
    }
    assert_eq!(registrations.load(Ordering::SeqCst), 1, "no second try");
    server.abort();
}
