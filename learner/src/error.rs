//! The learner's errors, and the one place they become gRPC statuses: every refusal the
//! learner's services send is a [`LearnerError`], and its code is chosen in
//! `impl From<LearnerError> for Status` below.

use etmapg_common::FieldError;
use tonic::Status;
use tonic_types::{ErrorDetails, StatusExt};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LearnerError {
    /// What the caller sent is malformed (INVALID_ARGUMENT), naming the field at fault
    /// (`train.lr`, `obs[5]`) where there is one.
    #[error("{0}")]
    Invalid(FieldError),
    /// No experiment of this id (NOT_FOUND).
    #[error("no experiment {0}")]
    NoExperiment(String),
    /// The experiment has ended, so it cannot be cancelled (FAILED_PRECONDITION).
    #[error("experiment {id} has already ended ({state})")]
    Ended { id: String, state: &'static str },
    /// The session is not open on the run in progress (FAILED_PRECONDITION): the actor must
    /// register again.
    #[error("session {0} is not open (the run ended or the session expired): register again")]
    NoSession(u64),
    /// A limit of the learner is reached (RESOURCE_EXHAUSTED): the caller may try later, or
    /// send less.
    #[error("{0}")]
    Exhausted(String),
    /// The learner's own failure (INTERNAL).
    #[error("{0}")]
    Internal(String),
}

impl LearnerError {
    /// INVALID_ARGUMENT about `field` (empty: the request as a whole).
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Invalid(FieldError::new(field, message))
    }
}

impl From<FieldError> for LearnerError {
    fn from(err: FieldError) -> Self {
        Self::Invalid(err)
    }
}

impl From<LearnerError> for Status {
    fn from(err: LearnerError) -> Self {
        let message = err.to_string();
        match err {
            LearnerError::Invalid(err) => invalid_argument(err),
            LearnerError::NoExperiment(_) => Status::not_found(message),
            LearnerError::Ended { .. } | LearnerError::NoSession(_) => {
                Status::failed_precondition(message)
            }
            LearnerError::Exhausted(_) => Status::resource_exhausted(message),
            LearnerError::Internal(_) => Status::internal(message),
        }
    }
}

/// INVALID_ARGUMENT with the message `field: what is wrong`; the field also travels as a
/// `google.rpc.BadRequest` violation, for clients that read details.
fn invalid_argument(err: FieldError) -> Status {
    let message = err.to_string();
    if err.field.is_empty() {
        return Status::invalid_argument(message);
    }
    Status::with_error_details(
        tonic::Code::InvalidArgument,
        message,
        ErrorDetails::with_bad_request_violation(err.field, err.message),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_error_has_its_code_and_an_invalid_field_travels_as_a_violation() {
        let cases = [
            (
                LearnerError::invalid("train.lr", "must be positive"),
                tonic::Code::InvalidArgument,
            ),
            (
                LearnerError::NoExperiment("exp-0007".into()),
                tonic::Code::NotFound,
            ),
            (
                LearnerError::Ended {
                    id: "exp-0007".into(),
                    state: "done",
                },
                tonic::Code::FailedPrecondition,
            ),
            (LearnerError::NoSession(3), tonic::Code::FailedPrecondition),
            (
                LearnerError::Exhausted("full".into()),
                tonic::Code::ResourceExhausted,
            ),
            (LearnerError::Internal("disk".into()), tonic::Code::Internal),
        ];
        for (err, code) in cases {
            let message = err.to_string();
            let status = Status::from(err);
            assert_eq!(status.code(), code, "{message}");
            assert_eq!(status.message(), message);
        }
        let status = Status::from(LearnerError::invalid("train.lr", "must be positive"));
        let violations = status.get_details_bad_request().expect("a BadRequest");
        assert_eq!(violations.field_violations[0].field, "train.lr");
        assert_eq!(
            violations.field_violations[0].description,
            "must be positive"
        );
        // A message without a field carries no violation.
        let status = Status::from(LearnerError::invalid("", "an upload with no parts"));
        assert!(status.get_details_bad_request().is_none());
        assert_eq!(
            LearnerError::Ended {
                id: "exp-0007".into(),
                state: "done"
            }
            .to_string(),
            "experiment exp-0007 has already ended (done)"
        );
    }
}
