"""Builds the package with its gRPC stubs generated from the repository's proto/etmapg.proto.

The stubs are not committed: they are made here, at build time, so they always match the proto
of the checkout the package is installed from. Install it from the repository (`pip install
./clients/python`); an editable install (`pip install -e`) does not run this step.
"""

import os
import re

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = os.path.dirname(os.path.abspath(__file__))
PROTO_DIR = os.path.normpath(os.path.join(HERE, "..", "..", "proto"))


class BuildWithStubs(build_py):
    def run(self):
        super().run()
        from grpc_tools import protoc

        out = os.path.join(self.build_lib, "etmapg_client")
        os.makedirs(out, exist_ok=True)
        proto = os.path.join(PROTO_DIR, "etmapg.proto")
        if not os.path.exists(proto):
            raise SystemExit(f"etmapg-client: {proto} not found (build from the repository)")
        status = protoc.main(
            [
                "grpc_tools.protoc",
                f"-I{PROTO_DIR}",
                f"--python_out={out}",
                f"--grpc_python_out={out}",
                proto,
            ]
        )
        if status != 0:
            raise SystemExit(f"etmapg-client: protoc failed on {proto}")
        # The generated service module imports its messages as a top-level module; inside the
        # package it must import them relatively.
        grpc_module = os.path.join(out, "etmapg_pb2_grpc.py")
        with open(grpc_module) as f:
            text = f.read()
        text = re.sub(r"^import etmapg_pb2 as", "from . import etmapg_pb2 as", text, flags=re.M)
        with open(grpc_module, "w") as f:
            f.write(text)


setup(cmdclass={"build_py": BuildWithStubs})
