//! Stopping an actor from outside: a watch channel every wait of the actor selects on.

use std::future::Future;
use std::sync::Arc;

use tokio::runtime::Runtime;
use tokio::sync::watch;

/// Switches from outside, shared by every clone: [`ActorControl::stop`] ends the actor after the
/// rollout in progress (it is not uploaded), [`ActorControl::kill`] abandons everything at once,
/// as if the process died. A wait of the actor's (a backoff, a registration, new weights) ends
/// the moment either is set.
#[derive(Debug, Clone)]
pub struct ActorControl(Arc<watch::Sender<Halt>>);

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum Halt {
    Run,
    Stop,
    Kill,
}

impl Default for ActorControl {
    fn default() -> Self {
        Self(Arc::new(watch::channel(Halt::Run).0))
    }
}

impl ActorControl {
    /// Ends the actor after the rollout in progress.
    pub fn stop(&self) {
        self.0.send_if_modified(|halt| {
            let first = *halt == Halt::Run;
            if first {
                *halt = Halt::Stop;
            }
            first
        });
    }

    /// Ends the actor at once, mid-rollout.
    pub fn kill(&self) {
        self.0.send_replace(Halt::Kill);
    }

    pub(crate) fn halted(&self) -> bool {
        *self.0.borrow() != Halt::Run
    }

    pub(crate) fn killed(&self) -> bool {
        *self.0.borrow() == Halt::Kill
    }

    /// Resolves once the actor is stopped or killed.
    pub(crate) async fn until_halted(&self) {
        let mut halt = self.0.subscribe();
        // The sender lives as long as `self`: the wait ends only by a halt.
        let _ = halt.wait_for(|h| *h != Halt::Run).await;
    }
}

/// `work` on the actor's runtime, or `None` if the actor is halted first.
pub(crate) fn unless_halted<F: Future>(
    runtime: &Runtime,
    control: &ActorControl,
    work: F,
) -> Option<F::Output> {
    runtime.block_on(async {
        tokio::select! {
            biased;
            () = control.until_halted() => None,
            out = work => Some(out),
        }
    })
}
