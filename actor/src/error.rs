//! What ends an actor's session, or the actor: the one error type of this crate. Only a lost
//! session is worth another try (the actor registers again); the rest end the actor with a
//! message that says what to fix.

/// Why a session or the actor stopped.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// The learner refused this actor (its registration, its token, or a rollout as malformed):
    /// trying again cannot help.
    #[error("the learner refused {what}: {message}")]
    Refused {
        what: &'static str,
        code: tonic::Code,
        message: String,
    },
    /// What the learner assigned cannot run here: a config this build does not read, weights of
    /// another shape (most likely an actor and a learner of different versions).
    #[error("the assignment cannot run here: {0:#}")]
    Incompatible(anyhow::Error),
    /// The session was lost: the learner went away, a deadline passed, a stream broke. The
    /// actor registers again.
    #[error("session lost: {0:#}")]
    Lost(anyhow::Error),
    /// The actor itself failed to start (its runtime or its channel).
    #[error("the actor cannot start: {0:#}")]
    Start(anyhow::Error),
}

impl ActorError {
    pub(crate) fn refused(what: &'static str, status: &tonic::Status) -> Self {
        Self::Refused {
            what,
            code: status.code(),
            message: status.message().to_string(),
        }
    }

    pub(crate) fn lost(err: impl Into<anyhow::Error>) -> Self {
        Self::Lost(err.into())
    }
}
