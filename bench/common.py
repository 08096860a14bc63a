"""What every benchmark script ends with."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
# the checkout's own eagc (with checkout_env), not whatever copy is installed
EAGC = [sys.executable, "-m", "eagc.cli"]


def checkout_env(**extra: str) -> dict[str, str]:
    """The environment of a benchmarked ``eagc``: this checkout first on PYTHONPATH, so it
    and every process it starts run the code beside this script (an A/B from a second
    checkout times that checkout), plus ``extra``."""
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, "PYTHONPATH": path, **extra}


def emit(results: dict, path: Path | None) -> int:
    """Print the results as JSON (and write them to ``path``); the script's exit code."""
    text = json.dumps(results, indent=1)
    print(text)
    if path:
        path.write_text(text + "\n")
    return 0
