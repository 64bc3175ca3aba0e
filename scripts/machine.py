"""The one-line machine description the benchmark scripts print above their tables."""

import platform


def describe():
    cpu = "unknown CPU"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"Machine: {cpu}, {platform.machine()}, Linux {platform.release()}, Python {platform.python_version()}."
