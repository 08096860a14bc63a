"""What every benchmark script ends with."""

from __future__ import annotations

import json
from pathlib import Path


def emit(results: dict, path: Path | None) -> int:
    """Print the results as JSON (and write them to ``path``); the script's exit code."""
    text = json.dumps(results, indent=1)
    print(text)
    if path:
        path.write_text(text + "\n")
    return 0
