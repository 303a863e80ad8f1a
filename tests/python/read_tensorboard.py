"""Reads a run's TensorBoard event files with TensorBoard's own reader and
prints every scalar as JSON: {tag: [[step, value, wall_time], ...]}."""
import json
import sys

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

acc = EventAccumulator(sys.argv[1], size_guidance={"scalars": 0})  # 0: keep all
acc.Reload()
out = {
    tag: [[s.step, s.value, s.wall_time] for s in acc.Scalars(tag)]
    for tag in acc.Tags()["scalars"]
}
json.dump(out, sys.stdout)
