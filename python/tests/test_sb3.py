"""Stable-Baselines3's HER runs on hindsight/Push-v0 unmodified: the
documented example, run for a few hundred env steps."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

if not os.environ.get("CI"):
    # deploy/test.sh always installs it; elsewhere its absence is a skip.
    pytest.importorskip("stable_baselines3")

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "sb3_her_push.py"


def test_the_sb3_her_example_trains_and_evaluates_on_push():
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out = subprocess.run(
        [sys.executable, str(EXAMPLE), "--steps", "400", "--eval-every", "200",
         "--eval-episodes", "2", "--learning-starts", "100"],
        capture_output=True, text=True, timeout=600, env=env,
    )
    assert out.returncode == 0, out.stderr[-4000:]
    lines = [json.loads(l) for l in out.stdout.splitlines() if l.startswith("{")]
    assert [l["env_steps"] for l in lines] == [200, 400, 400], out.stdout
    assert 0.0 <= lines[-1]["final_test_success"] <= 1.0
