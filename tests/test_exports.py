"""The export format on its own (ctoprl.storage.exports): ``write_export`` then
``read_export`` gives back the tensors, the metadata and the config; a damaged or foreign
export is a one-line CheckpointError naming the file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

from ctoprl.algo.networks import MLPLayout
from ctoprl.storage import exports
from ctoprl.storage.checkpoints import CheckpointError
from ctoprl.storage.exports import EXPORT_FORMAT, read_export, write_export
from ctoprl.storage.schema import NETWORK_ROWS

METADATA = {"env_id": "Hopper-v5", "algo": "ctop", "seed": "3", "env_step": "300"}
CONFIG = {"config": {"env": "Hopper-v5", "algo": "ctop", "total_steps": 300},
          "action_low": [-1.0, -1.0], "action_high": [1.0, 1.0], "eval": None}


def tensors() -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {"actor.0.weight": torch.randn(11, 8, generator=g),
            "actor.0.bias": torch.randn(8, generator=g),
            "critic1.0.weight": torch.randn(14, 1, generator=g, dtype=torch.float64),
            "critic1.0.bias": torch.zeros(1)}


@pytest.fixture
def export(tmp_path) -> Path:
    out = tmp_path / "deep" / "export"  # made, parents too
    write_export(out, tensors(), METADATA, CONFIG, "# cTOP on Hopper-v5\n")
    return out


def refusal(folder: Path) -> str:
    with pytest.raises(CheckpointError) as info:
        read_export(folder)
    message = str(info.value)
    assert "\n" not in message, message
    return message


def test_an_export_reads_back_as_written(export):
    assert sorted(p.name for p in export.iterdir()) == ["README.md", "config.json",
                                                      "model.safetensors"]
    back, metadata, config = read_export(export)
    want = tensors()
    assert sorted(back) == sorted(want)
    for name, tensor in want.items():
        assert back[name].dtype == tensor.dtype and torch.equal(back[name], tensor), name
    assert metadata == {"format": EXPORT_FORMAT, **METADATA}
    assert config == {"format": EXPORT_FORMAT, **CONFIG}
    assert json.loads((export / "config.json").read_text()) == config  # plain JSON
    assert (export / "README.md").read_text() == "# cTOP on Hopper-v5\n"
    assert exports.is_export_dir(export) and not exports.is_export_dir(export.parent)
    assert not list(export.glob("*.tmp"))
    # writing again over it replaces the files
    write_export(export, {"actor.0.bias": torch.ones(2)}, {}, {}, "")
    back, metadata, config = read_export(export)
    assert list(back) == ["actor.0.bias"] and metadata == {"format": EXPORT_FORMAT}
    assert config == {"format": EXPORT_FORMAT}


def test_named_tensors_and_flat_stacks_are_inverses():
    actor, critic = MLPLayout((3, 4, 2)), MLPLayout((5, 4, 1))
    g = torch.Generator().manual_seed(1)
    stacks = {k: torch.randn(rows, (actor if k.startswith("actor") else critic).n_params,
                             generator=g) for k, rows in NETWORK_ROWS.items()}
    named = exports.named_tensors(stacks, actor, critic)
    assert named["actor.0.weight"].shape == (3, 4) and named["critic2_target.1.bias"].shape == (1,)
    back = exports.flat_stacks(named, actor, critic, "test export")
    assert sorted(back) == sorted(stacks)
    assert all(torch.equal(back[k], stacks[k]) for k in stacks)
    del named["critic2.1.weight"]
    with pytest.raises(CheckpointError, match="test export lacks the tensor 'critic2.1.weight'"):
        exports.flat_stacks(named, actor, critic, "test export")


def test_a_damaged_model_file_is_named(export):
    model = export / "model.safetensors"
    data = model.read_bytes()
    model.write_bytes(data[: len(data) // 2])
    assert refusal(export).startswith(f"model {str(model)!r} is corrupt or no safetensors "
                                      "file (")
    model.write_bytes(b"\x00" * 7)
    assert refusal(export).startswith(f"model {str(model)!r} is corrupt")


def test_a_foreign_file_is_refused(export, tmp_path):
    model, config = export / "model.safetensors", export / "config.json"
    # a safetensors file, but not one of ctoprl's exports
    save_file({"w": torch.zeros(2)}, str(model), metadata={"format": "pt"})
    assert refusal(export) == f"model {str(model)!r} is not a {EXPORT_FORMAT} file"
    save_file({"w": torch.zeros(2)}, str(model))  # no metadata at all
    assert refusal(export) == f"model {str(model)!r} is not a {EXPORT_FORMAT} file"
    config.write_text(json.dumps({"format": "something-else"}))
    assert refusal(export) == f"{str(config)!r} is not a {EXPORT_FORMAT} file"
    config.write_text("[1, 2]")
    assert refusal(export) == f"{str(config)!r} is not a {EXPORT_FORMAT} file"
    config.write_text("{not json")
    assert refusal(export).startswith(f"{str(config)!r} is no JSON file (")
    config.unlink()
    assert refusal(export) == f"export {str(export)!r} lacks config.json"
    assert refusal(tmp_path / "nothing") == (f"export {str(tmp_path / 'nothing')!r} lacks "
                                            "model.safetensors")
