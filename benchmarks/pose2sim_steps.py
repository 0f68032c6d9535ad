"""Run Pose2Sim steps on trial folders, inside Pose2Sim's own virtual environment.

Started by ``benchmarks/peer_pose2sim.py`` with the interpreter of the environment it creates
(``pose2sim`` from PyPI, never a dependency of flex2anim); it imports nothing from flex2anim.

    python pose2sim_steps.py JOB.json RESULT.json

``JOB.json``::

    {"configs": [{"path": ".../Config.toml", "template": true, "values": [{...}, ...]}, ...],
     "trials": [".../trial", ...],
     "steps": ["personAssociation", "triangulation", "filtering", "kinematics"]}

Each config file is written first: Pose2Sim's own ``Demo_SinglePerson/Config.toml`` template
(``template: true``) or nothing, with each table of ``values`` merged over it in turn.  Then every step runs on every
trial, called with the trial's path from inside it, as a user would.  ``RESULT.json`` gets the
seconds of each step of each trial.
"""

from __future__ import annotations

import json
from importlib.metadata import version
import os
import sys
import time
from pathlib import Path

import rtoml
from Pose2Sim import Pose2Sim


def merged(base: dict, values: dict) -> dict:
    """``base`` with ``values`` written over it, nested tables merged key by key."""
    out = dict(base)
    for key, value in values.items():
        out[key] = merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def main() -> None:
    job = json.loads(Path(sys.argv[1]).read_text())
    template = rtoml.load(Path(Pose2Sim.__file__).resolve().parent / "Demo_SinglePerson" / "Config.toml")
    for config in job["configs"]:
        values = template if config["template"] else {}
        for layer in config["values"]:
            values = merged(values, layer)
        Path(config["path"]).write_text(rtoml.dumps(values))
    seconds: list[dict[str, float]] = []
    for trial in job["trials"]:
        os.chdir(trial)
        times = {}
        for step in job["steps"]:
            start = time.perf_counter()
            getattr(Pose2Sim, step)(str(trial))
            times[step] = time.perf_counter() - start
        seconds.append(times)
    Path(sys.argv[2]).write_text(json.dumps({"version": version("pose2sim"), "seconds": seconds}))


if __name__ == "__main__":
    main()
