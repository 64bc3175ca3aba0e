//! `ExperimentService`: submit, get, list, cancel and watch experiments.

use std::sync::Arc;

use etmapg_proto::{self as proto, experiment_service_server::ExperimentService};
use tokio::sync::{broadcast, mpsc};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status};

use crate::error::LearnerError;
use crate::hub::{Hub, Watch};
use crate::metrics::{MetricsRow, parse_metrics};

use super::Stream_;

pub(super) struct Experiments(pub(super) Arc<Hub>);

#[tonic::async_trait]
impl ExperimentService for Experiments {
    async fn submit(
        &self,
        request: Request<proto::SubmitRequest>,
    ) -> Result<Response<proto::SubmitResponse>, Status> {
        let request = request.into_inner();
        let id = self.0.submit(&request.config_toml, &request.seeds, None)?;
        tracing::info!(experiment = %id, "submitted");
        Ok(Response::new(proto::SubmitResponse { id }))
    }

    async fn get(
        &self,
        request: Request<proto::ExperimentRef>,
    ) -> Result<Response<proto::Experiment>, Status> {
        let id = request.into_inner().id;
        let experiment = self.0.get(&id).ok_or(LearnerError::NoExperiment(id))?;
        Ok(Response::new(experiment))
    }

    async fn list(
        &self,
        request: Request<proto::ListRequest>,
    ) -> Result<Response<proto::ListResponse>, Status> {
        let request = request.into_inner();
        let size = match request.page_size {
            0 => 100,
            n @ 1..=1000 => n as usize,
            n => {
                return Err(
                    LearnerError::invalid("page_size", format!("at most 1000, got {n}")).into(),
                );
            }
        };
        // A page token is the id of the last experiment of the page before.
        let after = request.page_token;
        if !after.is_empty() && self.0.get(&after).is_none() {
            return Err(LearnerError::invalid(
                "page_token",
                format!("{after:?} is not a token of this learner"),
            )
            .into());
        }
        let (experiments, next) = self.0.list(&after, size);
        Ok(Response::new(proto::ListResponse {
            experiments,
            next_page_token: next.unwrap_or_default(),
        }))
    }

    async fn cancel(
        &self,
        request: Request<proto::ExperimentRef>,
    ) -> Result<Response<proto::Experiment>, Status> {
        let id = request.into_inner().id;
        Ok(Response::new(self.0.cancel(&id)?))
    }

    type WatchMetricsStream = Stream_<proto::WatchEvent>;

    async fn watch_metrics(
        &self,
        request: Request<proto::ExperimentRef>,
    ) -> Result<Response<Self::WatchMetricsStream>, Status> {
        let id = request.into_inner().id;
        let Watch {
            now,
            metrics,
            mut events,
        } = self.0.watch(&id).ok_or(LearnerError::NoExperiment(id))?;
        let (tx, rx) = mpsc::channel(64);
        tokio::spawn(async move {
            let ended = |e: &proto::Experiment| {
                matches!(
                    e.state(),
                    proto::ExperimentState::Done
                        | proto::ExperimentState::Failed
                        | proto::ExperimentState::Cancelled
                )
            };
            let over = ended(&now);
            let first = proto::WatchEvent {
                event: Some(proto::watch_event::Event::Experiment(now)),
            };
            if tx.send(Ok(first)).await.is_err() {
                return;
            }
            // The rows so far, from each run's metrics.csv (none before its first update); per
            // run, the last update sent.
            let mut replayed = std::collections::BTreeMap::new();
            for (run, path) in metrics {
                let logged = tokio::task::spawn_blocking(move || logged_rows(&path))
                    .await
                    .unwrap_or_default();
                if let Some(last) = logged.last() {
                    replayed.insert(run, last.update);
                }
                for row in &logged {
                    let event = proto::WatchEvent {
                        event: Some(proto::watch_event::Event::Metrics(row.to_wire(run))),
                    };
                    if tx.send(Ok(event)).await.is_err() {
                        return;
                    }
                }
            }
            if over {
                return;
            }
            loop {
                match events.recv().await {
                    Ok(event) => {
                        let last = matches!(
                            &event.event,
                            Some(proto::watch_event::Event::Experiment(e)) if ended(e)
                        );
                        // A row logged while the file was read came both ways: sent once.
                        if let Some(proto::watch_event::Event::Metrics(row)) = &event.event
                            && replayed
                                .get(&row.run)
                                .is_some_and(|&seen| row.update <= seen)
                        {
                            continue;
                        }
                        if tx.send(Ok(event)).await.is_err() || last {
                            return;
                        }
                    }
                    // A slow watcher misses rows, never the end.
                    Err(broadcast::error::RecvError::Lagged(_)) => continue,
                    Err(broadcast::error::RecvError::Closed) => return,
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }
}

/// The whole rows of a run's metrics.csv: none before the file exists, and a last line still
/// being written is left to the live stream.
fn logged_rows(path: &std::path::Path) -> Vec<MetricsRow> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    let whole = &text[..text.rfind('\n').map_or(0, |end| end + 1)];
    parse_metrics(whole).unwrap_or_else(|err| {
        tracing::warn!("replaying {}: {err:#}", path.display());
        Vec::new()
    })
}
