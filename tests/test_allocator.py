"""The heap policy lfcc's stages run under (pipeline/allocator.py): freed frame-sized blocks are reused,
not faulted in again."""
import json
import platform
import subprocess
import sys

import pytest

GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"

# Page faults of each of ten forward frames of the paper's network at 8k particles (the bench's scene).
CHILD = """
import json, resource, torch
from pipeline.allocator import keep_freed_memory, freed_memory_kept
from pipeline.bench.ops import bench_scene
from pipeline.config import ModelConfig
from pipeline.model.cconv_net import CConvNet
kept = keep_freed_memory()
torch.manual_seed(0)
pos, vel, box, normals = bench_scene(8000)
net = CConvNet(ModelConfig())
def faults(): return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
per_frame = []
with torch.no_grad():
    for _ in range(10):
        start = faults()
        net(pos, vel, box, normals)
        per_frame.append(faults() - start)
print(json.dumps({"kept": kept, "in_force": freed_memory_kept(), "faults": per_frame}))
"""


@pytest.mark.skipif(not GLIBC, reason="the policy is glibc's mallopt; elsewhere the default heap stays")
def test_kept_freed_memory_lets_a_frame_reuse_the_last_frames_pages():
    proc = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["kept"] and result["in_force"]
    # The first frame faults its ~80 MiB in; from the fifth on, frames mostly reuse them: measured here, 94-327
    # pages a frame on average against ~20,000 in the first (the worker threads' heaps still return some).
    # glibc's default heap mapped thousands afresh in most frames: 0-13,657 a frame, ~25 % of the first's.
    first, later = result["faults"][0], result["faults"][4:]
    assert first > 5000 and sum(later) / len(later) < 0.05 * first, result["faults"]


def test_every_lfcc_stage_runs_under_the_policy(monkeypatch):
    from pipeline import allocator, cli, config

    calls = []
    monkeypatch.setattr(allocator, "keep_freed_memory", lambda: calls.append(True) or True)
    monkeypatch.setattr(config, "validate", lambda cfg: None)
    monkeypatch.setattr(cli.importlib, "import_module", lambda name: type("M", (), {"run": lambda cfg: cfg}))
    assert cli._run_task("demo", cli.STAGES["demo"], "cfg") == "cfg"
    assert calls == [True]
