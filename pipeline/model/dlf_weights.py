"""Import and export the reference implementation's (DeepLagrangianFluids) state_dict layout.

DLF keys: conv0_fluid / conv0_obstacle / conv1-3 . {kernel [kz,ky,kx,Cin,Cout], bias, offset},
dense0_fluid / dense1-3 . {weight, bias}, and gravity. Ours are the same names without
`offset` (Open3D ignores it with align_corners) and `gravity` (a constant of the step).
Files are read with weights_only=True: never unpickled.
"""
from __future__ import annotations

from pathlib import Path

import torch

from pipeline.errors import UserInputError
from pipeline.scenes import world

GRAVITY = torch.tensor(world.GRAVITY)  # the reference's weights file stores it
CONVS = ("conv0_fluid", "conv0_obstacle", "conv1", "conv2", "conv3")


class WeightsError(UserInputError):
    pass


def from_dlf(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    ours = {}
    for key, value in state.items():
        if key == "gravity":
            if not torch.allclose(value.float(), GRAVITY, atol=1e-4):
                raise WeightsError(f"gravity {value.tolist()} differs from {GRAVITY.tolist()}: not supported")
            continue
        if key.endswith(".offset"):
            if value.abs().max() != 0:
                raise WeightsError(f"{key} is non-zero; offsets are ignored with align_corners and not supported")
            continue
        ours[key] = value
    return ours


def to_dlf(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    dlf = {"gravity": GRAVITY.clone()}
    for key, value in state.items():
        dlf[key] = value
        if key.endswith(".kernel") and key.split(".")[0] in CONVS:
            dlf[key.replace(".kernel", ".offset")] = torch.zeros(3, dtype=value.dtype)
    return dlf


def dlf_state(path: Path, model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """A DLF weights file as our state_dict for `model`: tensors only, the network's keys and shapes (names the
    first that differs). The caller loads it with checkpoint.load_weights, which checks finiteness."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 (any unreadable file gets one clear message)
        raise WeightsError(f"{path}: not a readable weights file ({type(err).__name__}: {err})") from None
    if not isinstance(state, dict):
        raise WeightsError(f"{path}: expected a state_dict, found {type(state).__name__}")
    not_tensors = [f"{k} ({type(v).__name__})" for k, v in state.items() if not isinstance(v, torch.Tensor)]
    if not_tensors:
        raise WeightsError(f"{path}: not a DLF weights file: {', '.join(not_tensors[:3])} "
                           f"{'is not a tensor' if len(not_tensors) == 1 else 'are not tensors'}")
    ours = from_dlf(state)
    expected = model.state_dict()
    missing, unexpected = set(expected) - set(ours), set(ours) - set(expected)
    if missing or unexpected:
        raise WeightsError(f"{path}: keys differ from the network: missing {sorted(missing)}, "
                           f"unexpected {sorted(unexpected)}")
    for key, value in ours.items():
        if tuple(value.shape) != tuple(expected[key].shape):
            raise WeightsError(f"{path}: {key} has shape {tuple(value.shape)}, the network expects "
                               f"{tuple(expected[key].shape)}")
    return ours
