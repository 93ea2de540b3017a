"""The JSON-lines record of `densepack bench paper`: one line per placement, one per finished trial.

`placements.jsonl` holds every placement (the `pack --json` record plus its trial's key,
configuration and seed); `trials.jsonl` holds each finished trial's summary, final poses and wall
seconds; `invocations.jsonl` one line per invocation. A trial's placements are written before
its trial line, so a trial line means the trial is complete; a rerun skips the keys found there,
and placements of a trial that never got its line (an interrupted run) are ignored, matched by
the attempt's `run_id`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

TRIALS = "trials.jsonl"
PLACEMENTS = "placements.jsonl"
INVOCATIONS = "invocations.jsonl"


class TrialStore:
    """Append-only trial and placement records under one output folder."""

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)

    def finished_keys(self) -> set[str]:
        return {t["key"] for t in _read(self.out / TRIALS)}

    def append(self, record: dict[str, Any]) -> None:
        """Store one finished trial: `record` as returned by bench.paper_run.run_trial."""
        meta = {k: record[k] for k in ("key", "run_id", "configuration", "seed")}
        _append(self.out / PLACEMENTS, [{**meta, "k": k, **p} for k, p in enumerate(record["placements"])])
        _append(self.out / TRIALS, [{k: v for k, v in record.items() if k != "placements"}])

    def append_invocation(self, record: dict[str, Any]) -> None:
        """One line per `bench paper` invocation: its command, trials run and skipped, wall seconds."""
        _append(self.out / INVOCATIONS, [record])

    def invocations(self) -> list[dict[str, Any]]:
        return _read(self.out / INVOCATIONS)

    def load(self) -> list[dict[str, Any]]:
        """Every finished trial (the last record of a key wins) with its placements put back."""
        trials = {t["key"]: t for t in _read(self.out / TRIALS)}
        placements: dict[str, list[dict[str, Any]]] = {}
        for p in _read(self.out / PLACEMENTS):
            placements.setdefault(p["run_id"], []).append(p)
        out = []
        for t in trials.values():
            ps = sorted(placements.get(t["run_id"], []), key=lambda p: p["k"])
            out.append({**t, "placements": ps})
        return out


def _append(path: Path, rows: list[dict[str, Any]]) -> None:
    """Append JSON lines, first ending a line a killed run left unfinished so the new rows stay whole."""
    with path.open("a+b") as f:
        if f.tell() > 0:
            f.seek(-1, 2)
            if f.read(1) != b"\n":
                f.write(b"\n")
        f.write("".join(json.dumps(r) + "\n" for r in rows).encode())
        f.flush()


def _read(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a line cut short by a killed run: that trial is simply run again
    return rows
