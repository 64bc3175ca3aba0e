//! The policy server's own thread, for the Act streams of remote actors: no forward pass runs on
//! the async runtime. A stream's request is checked against its session, queued on a bounded
//! channel, and awaited; the thread takes every request waiting (up to [`MAX_BATCH_ROWS`] rows),
//! answers them with one forward pass ([`PolicyServer::act_many`]) and sends each answer back. A
//! full queue refuses the request at once with RESOURCE_EXHAUSTED, so a burst cannot grow the
//! queue or its latency without bound.
//!
//! The embedded mode's actor calls [`crate::service::act`] on its own thread instead, which
//! answers one request the same way without the queue.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::time::Instant;

use etmapg_common::policy::{ActRequest, ActResponse};
use tokio::sync::oneshot;
use tonic::Status;

use crate::active_run::ActiveRun;
use crate::error::LearnerError;
use crate::hub::Hub;

/// Requests waiting at most, by default: one per actor of a large fleet.
pub const DEFAULT_QUEUE: usize = 1024;

/// Rows (triggered agents) answered by one forward pass at most.
pub const MAX_BATCH_ROWS: usize = 4096;

/// One request on its way to the thread.
struct Job {
    active: Arc<ActiveRun>,
    session: u64,
    request: ActRequest,
    queued: Instant,
    reply: oneshot::Sender<Result<ActResponse, Status>>,
}

/// The handle the Act streams queue on; the thread ends when the last handle is dropped.
#[derive(Clone)]
pub struct Inference {
    queue: SyncSender<Job>,
    capacity: usize,
}

impl Inference {
    /// Starts the thread with a queue of `capacity` requests.
    pub fn start(capacity: usize) -> std::io::Result<Self> {
        let (queue, jobs) = std::sync::mpsc::sync_channel(capacity.max(1));
        std::thread::Builder::new()
            .name("policy server".into())
            .spawn(move || serve(&jobs))?;
        Ok(Self { queue, capacity })
    }

    /// The answer to `request` of `session`, from the thread.
    pub async fn act(
        &self,
        hub: &Hub,
        session: u64,
        request: ActRequest,
    ) -> Result<ActResponse, Status> {
        let queued = Instant::now();
        let active = crate::service::session_run(hub, session, &request)?;
        let (reply, answer) = oneshot::channel();
        let job = Job {
            active,
            session,
            request,
            queued,
            reply,
        };
        self.queue.try_send(job).map_err(|err| match err {
            TrySendError::Full(_) => Status::from(LearnerError::Exhausted(format!(
                "the policy server has {} requests waiting: try again shortly",
                self.capacity
            ))),
            TrySendError::Disconnected(_) => {
                Status::from(LearnerError::Internal("the policy server stopped".into()))
            }
        })?;
        answer.await.unwrap_or_else(|_| {
            Err(LearnerError::Internal("the policy server stopped".into()).into())
        })
    }
}

/// The thread: a batch of every request waiting, answered together, until the queue closes.
fn serve(jobs: &Receiver<Job>) {
    while let Ok(first) = jobs.recv() {
        let mut rows = first.request.len();
        let mut batch = vec![first];
        while rows < MAX_BATCH_ROWS {
            let Ok(job) = jobs.try_recv() else { break };
            rows += job.request.len();
            batch.push(job);
        }
        // Requests of one run share a forward pass (runs side by side each have their own policy
        // server, and a request queued just before a run ended may meet one of the next).
        while !batch.is_empty() {
            let active = batch[0].active.clone();
            let (same, rest): (Vec<Job>, Vec<Job>) = batch
                .into_iter()
                .partition(|job| Arc::ptr_eq(&job.active, &active));
            answer(&active, same);
            batch = rest;
        }
    }
}

/// Answers `jobs`, all of run `active`, with one forward pass over those that are well-formed.
fn answer(active: &ActiveRun, jobs: Vec<Job>) {
    let answers = {
        let requests: Vec<(u64, &ActRequest)> =
            jobs.iter().map(|job| (job.session, &job.request)).collect();
        crate::service::answer_all(active, &requests)
    };
    for (job, answer) in jobs.into_iter().zip(answers) {
        if answer.is_ok() {
            crate::telemetry::record_act_latency(job.queued.elapsed());
        }
        let _ = job.reply.send(answer);
    }
}
