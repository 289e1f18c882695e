"""The machine line every benchmark writes beside its numbers (shared by the scripts in bench/)."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def machine() -> str:
    """``"Linux x86_64, 2 cores (CPU model), Python 3.11.7"``."""
    cpu = "unknown CPU"
    try:
        cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                    if line.startswith("model name")), cpu)
    except OSError:
        pass
    return f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores ({cpu}), Python {platform.python_version()}"
