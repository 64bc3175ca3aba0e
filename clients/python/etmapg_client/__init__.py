"""A Python client for the etmapg learner's gRPC API (`proto/etmapg.proto`).

    from etmapg_client import Client

    with Client("127.0.0.1:50051") as learner:
        experiment_id = learner.submit(open("configs/matrix_game/et_ippo.toml").read(), seeds=[0, 1])
        for row in learner.metrics(experiment_id):
            print(row["update"], row["episode_return"], row["trigger_rate"])
        print(learner.status(experiment_id)["summaries"])

Experiments come back as dicts (the fields of the proto's `Experiment`, its state as a name,
its summaries parsed from JSON) and metrics rows as dicts keyed by the columns of `metrics.csv`
(plus `run`, the seed's index). A refused call raises `EtmapgError`.
"""

from .client import Client, EtmapgError, STATES

__all__ = ["Client", "EtmapgError", "STATES"]
