//! The trigger-path weights an actor pulls: the latest version its weights stream delivered,
//! and waiting for the version a rollout must start from.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Duration;

use etmapg_common::model::Weights;
use tokio::sync::watch;

use crate::error::ActorError;

/// How many of the latest versions an actor keeps, so that one collecting ahead
/// (`train.collect_ahead`) can start from exactly the version it needs after newer ones came.
pub(crate) const KEPT_VERSIONS: usize = 4;

#[derive(Clone)]
pub(crate) enum WeightsState {
    Waiting,
    /// The latest versions delivered, oldest first, at most [`KEPT_VERSIONS`].
    Ready(VecDeque<(u64, Arc<Weights>)>),
    Ended,
    /// Weights this actor cannot install.
    Malformed(String),
    /// The stream broke.
    Failed(String),
}

/// Waits until the pulled weights reach `version`; `None` when the run ended. The latest
/// version from `version` on, or with `exact` that version itself where it is still kept (else
/// the latest).
pub(crate) async fn wait_for_version(
    rx: &mut watch::Receiver<WeightsState>,
    version: u64,
    exact: bool,
    timeout: Duration,
) -> Result<Option<(u64, Arc<Weights>)>, ActorError> {
    let lost = |why: String| ActorError::Lost(anyhow::anyhow!(why));
    let wait = async {
        loop {
            match &*rx.borrow_and_update() {
                WeightsState::Ready(kept) if kept.back().is_some_and(|(v, _)| *v >= version) => {
                    let wanted = exact
                        .then(|| kept.iter().find(|(v, _)| *v == version))
                        .flatten();
                    let (v, weights) = wanted.or(kept.back()).expect("a kept version");
                    return Ok(Some((*v, weights.clone())));
                }
                WeightsState::Ended => return Ok(None),
                WeightsState::Malformed(why) => {
                    return Err(ActorError::Incompatible(anyhow::anyhow!(
                        "malformed weights: {why}"
                    )));
                }
                WeightsState::Failed(why) => {
                    return Err(lost(format!("the weights stream failed: {why}")));
                }
                _ => {}
            }
            if rx.changed().await.is_err() {
                return Err(lost("the weights stream stopped".into()));
            }
        }
    };
    tokio::time::timeout(timeout, wait)
        .await
        .unwrap_or_else(|_| {
            Err(lost(format!(
                "no policy version {version} within {timeout:?}"
            )))
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kept(versions: &[u64]) -> WeightsState {
        WeightsState::Ready(
            versions
                .iter()
                .map(|&v| (v, Arc::new(Weights::default())))
                .collect(),
        )
    }

    #[tokio::test]
    async fn an_actor_takes_the_latest_version_or_exactly_the_one_it_needs() {
        let (_tx, mut rx) = watch::channel(kept(&[3, 4, 5]));
        let t = Duration::from_millis(50);
        let got =
            |r: Result<Option<(u64, Arc<Weights>)>, ActorError>| r.ok().flatten().map(|w| w.0);
        assert_eq!(got(wait_for_version(&mut rx, 4, false, t).await), Some(5));
        assert_eq!(got(wait_for_version(&mut rx, 4, true, t).await), Some(4));
        // No longer kept: the latest.
        assert_eq!(got(wait_for_version(&mut rx, 2, true, t).await), Some(5));
        // Not delivered yet: the wait runs out.
        let late = wait_for_version(&mut rx, 6, true, t).await;
        assert!(matches!(late, Err(ActorError::Lost(_))));
    }
}
