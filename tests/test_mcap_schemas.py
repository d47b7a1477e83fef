"""Every message a real run records validates against the JSON schema registered for its channel
(read with the stock ``mcap`` reader, checked with ``jsonschema``), so a reader that trusts the
schemas — Foxglove, or our own loader — gets what they promise."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("schemas")
    cmd = [sys.executable, "-m", "dynarm.train", "task=DynArmEnv1", "episodes=3", "train.learning_starts=40",
           "eval.trials=2", "progress=false", "compile=false", f"out_dir={out}"]
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=600)
    (run,) = out.glob("DynArmEnv1-*")
    return run


def test_every_recorded_message_validates_against_its_channel_schema(run_dir):
    files = sorted(run_dir.rglob("*.mcap"))
    assert {f.name.split("-")[0] for f in files} >= {"train", "eval"}
    counts: dict[str, int] = {}
    for path in files:
        with open(path, "rb") as f:
            reader = make_reader(f)
            validators = {}
            for schema, channel, message in reader.iter_messages():
                assert schema is not None and schema.encoding == "jsonschema" and channel.message_encoding == "json"
                if schema.id not in validators:
                    spec = json.loads(schema.data)
                    jsonschema.Draft202012Validator.check_schema(spec)
                    validators[schema.id] = jsonschema.Draft202012Validator(spec)
                errors = list(validators[schema.id].iter_errors(json.loads(message.data)))
                assert not errors, f"{path.name} {channel.topic}: {errors[0].message} at {list(errors[0].path)}"
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
    for topic in ("/train/step", "/train/episode", "/train/scene", "/eval/step", "/eval/episode"):
        assert counts.get(topic, 0) > 0, (topic, counts)


def test_the_registered_schemas_pin_vector_lengths(run_dir):
    """Vectors are declared with their exact length, so a schema one item off is caught above."""
    (path,) = sorted(run_dir.glob("mcap/train-00000.mcap"))
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    step = next(json.loads(s.data) for s in summary.schemas.values() if s.name == "dynarm.Step")
    arrays = {k: p for k, p in step["properties"].items() if p.get("type") == "array"}
    assert {"q", "action", "qdot"} <= set(arrays)
    for k in ("q", "action", "qdot"):
        assert arrays[k]["minItems"] == arrays[k]["maxItems"] == 6, k
