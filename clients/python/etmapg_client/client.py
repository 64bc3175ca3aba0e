"""The client: one channel to a learner, its experiment service as plain Python calls."""

import json
from typing import Dict, Iterable, Iterator, List, Optional

import grpc

from . import etmapg_pb2 as pb
from . import etmapg_pb2_grpc as rpc

# The proto's experiment states, by number, as the names `etmapg status` prints.
STATES = {
    value.number: value.name.removeprefix("EXPERIMENT_STATE_").lower()
    for value in pb.ExperimentState.DESCRIPTOR.values
}
ENDED = {"done", "failed", "cancelled"}


class EtmapgError(Exception):
    """A call the learner refused or could not answer.

    `code` is the gRPC status name (`INVALID_ARGUMENT`, `NOT_FOUND`, ...) and `message` the
    learner's message; for INVALID_ARGUMENT it starts with the path of the field at fault, which
    is also `field` (`train.lr`).
    """

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message
        self.field = message.split(":", 1)[0] if code == "INVALID_ARGUMENT" and ":" in message else ""


def _call(method, request, timeout):
    try:
        return method(request, timeout=timeout)
    except grpc.RpcError as err:
        raise EtmapgError(err.code().name, err.details() or "") from None


def _fields(message) -> Dict:
    return {field.name: getattr(message, field.name) for field in message.DESCRIPTOR.fields}


def experiment_dict(experiment) -> Dict:
    """An `Experiment` message as a dict: state as a name, accounting nested, lists as lists,
    summaries parsed from their JSON text (None for a run not finished), the runs in progress
    as dicts with their accounting nested."""
    out = _fields(experiment)
    out["state"] = STATES.get(experiment.state, "unspecified")
    out["accounting"] = _fields(experiment.accounting)
    out["seeds"] = list(experiment.seeds)
    out["run_dirs"] = list(experiment.run_dirs)
    out["summaries"] = [json.loads(text) if text else None for text in experiment.summaries]
    out["runs"] = [
        dict(_fields(run), accounting=_fields(run.accounting)) for run in experiment.runs
    ]
    return out


def metrics_dict(row) -> Dict:
    """A `MetricsRow` message as a dict keyed by the columns of `metrics.csv` (and `run`)."""
    return _fields(row)


class Client:
    """A connection to one learner, e.g. `Client("127.0.0.1:50051", token=...)`.

    `timeout` bounds every unary call, in seconds; `watch` and `metrics` stream until the
    experiment ends.
    """

    def __init__(self, address: str = "127.0.0.1:50051", token: Optional[str] = None,
                 timeout: float = 30.0):
        address = address.removeprefix("http://")
        # Keepalive pings, as etmapg's own clients send them, so that a stream across a broken
        # network fails instead of waiting forever.
        options = [
            ("grpc.keepalive_time_ms", 30_000),
            ("grpc.keepalive_timeout_ms", 20_000),
            ("grpc.keepalive_permit_without_calls", 1),
        ]
        self._channel = grpc.insecure_channel(address, options=options)
        if token:
            auth = _BearerToken(token)
            self._channel = grpc.intercept_channel(self._channel, auth)
        self._experiments = rpc.ExperimentServiceStub(self._channel)
        self._timeout = timeout

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        self._channel.close()

    def submit(self, config_toml: str, seeds: Iterable[int] = ()) -> str:
        """Queues an experiment of a config's TOML text for `seeds` (the config's `train.seed`
        if none); returns its id."""
        request = pb.SubmitRequest(config_toml=config_toml, seeds=list(seeds))
        return _call(self._experiments.Submit, request, self._timeout).id

    def status(self, experiment_id: str) -> Dict:
        """The experiment as it is now."""
        request = pb.ExperimentRef(id=experiment_id)
        return experiment_dict(_call(self._experiments.Get, request, self._timeout))

    def list(self, page_size: int = 100) -> List[Dict]:
        """Every experiment of the learner, oldest first (fetched a page at a time)."""
        experiments, token = [], ""
        while True:
            request = pb.ListRequest(page_size=page_size, page_token=token)
            page = _call(self._experiments.List, request, self._timeout)
            experiments.extend(experiment_dict(e) for e in page.experiments)
            token = page.next_page_token
            if not token:
                return experiments

    def cancel(self, experiment_id: str) -> Dict:
        """Cancels a queued or running experiment; returns it as it is then."""
        request = pb.ExperimentRef(id=experiment_id)
        return experiment_dict(_call(self._experiments.Cancel, request, self._timeout))

    def watch(self, experiment_id: str) -> Iterator[Dict]:
        """The experiment's events until it ends: `{"experiment": {...}}` for the experiment
        (first as it is, then at every change of state) and `{"metrics": {...}}` for each row of
        its current run, those logged before the call first."""
        stream = self._experiments.WatchMetrics(pb.ExperimentRef(id=experiment_id))
        try:
            for event in stream:
                kind = event.WhichOneof("event")
                if kind == "experiment":
                    yield {"experiment": experiment_dict(event.experiment)}
                elif kind == "metrics":
                    yield {"metrics": metrics_dict(event.metrics)}
        except grpc.RpcError as err:
            raise EtmapgError(err.code().name, err.details() or "") from None
        finally:
            stream.cancel()

    def metrics(self, experiment_id: str) -> Iterator[Dict]:
        """Only the metrics rows of `watch`, until the experiment ends."""
        for event in self.watch(experiment_id):
            if "metrics" in event:
                yield event["metrics"]

    def wait(self, experiment_id: str) -> Dict:
        """Follows the experiment to its end and returns it then (watching again if a stream
        ends before the experiment does)."""
        while True:
            last = None
            for event in self.watch(experiment_id):
                last = event.get("experiment", last)
            if last is not None and last["state"] in ENDED:
                return last
            now = self.status(experiment_id)
            if now["state"] in ENDED:
                return now


class _BearerToken(grpc.UnaryUnaryClientInterceptor, grpc.UnaryStreamClientInterceptor):
    """Adds `authorization: Bearer <token>` to every call."""

    def __init__(self, token: str):
        self._metadata = ("authorization", f"Bearer {token}")

    def _with_token(self, details):
        metadata = list(details.metadata or []) + [self._metadata]
        return _CallDetails(details, metadata)

    def intercept_unary_unary(self, continuation, details, request):
        return continuation(self._with_token(details), request)

    def intercept_unary_stream(self, continuation, details, request):
        return continuation(self._with_token(details), request)


class _CallDetails(grpc.ClientCallDetails):
    def __init__(self, details, metadata):
        self.method = details.method
        self.timeout = details.timeout
        self.metadata = metadata
        self.credentials = details.credentials
        self.wait_for_ready = details.wait_for_ready
        self.compression = getattr(details, "compression", None)
