"""DistributedDataParallel training on the CPU: two gloo processes launched by torchrun end with
identical parameters after training on different batches (gradients were averaged)."""

import socket
import subprocess
import sys
from pathlib import Path

import torch


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_gloo_processes_stay_in_sync(tmp_path):
    worker = Path(__file__).with_name("ddp_worker.py")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_addr=127.0.0.1",
           f"--master_port={_free_port()}", str(worker), str(tmp_path / "rank")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    errors = [line for line in (r.stdout + r.stderr).splitlines() if "Error" in line or "error" in line or "terminate" in line]
    assert r.returncode == 0, "\n".join(errors[:20]) + "\n" + r.stderr[-1500:]
    a = torch.load(tmp_path / "rank0.pt", weights_only=True)
    b = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert (a["size"], b["size"]) == (2, 2)
    assert torch.equal(a["params"], b["params"])
    # and training moved them (from the same seed-0 initialisation)
    torch.manual_seed(0)
    from dvrkds.correction.model import CorrectionNet, ModelConfig

    init = CorrectionNet(ModelConfig(depth=1, dim=32, mlp_hidden=32, fusion_hidden=32, dropout=0.0))
    torch.nn.init.normal_(init.fusion[-1].weight, std=0.01)
    flat = torch.cat([p.detach().reshape(-1) for p in init.parameters()])
    assert not torch.equal(flat, a["params"])


def test_process_zero_cleans_up_only_after_every_process_is_done(tmp_path):
    shared = tmp_path / "resume"
    shared.mkdir()
    worker = Path(__file__).with_name("ddp_cleanup_worker.py")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_addr=127.0.0.1",
           f"--master_port={_free_port()}", str(worker), str(shared)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert not shared.exists()


def test_resumed_training_under_torchrun_equals_the_uninterrupted_run(tmp_path):
    """Two gloo processes: one resume state for both (written by process 0), and training resumed
    from it equals the uninterrupted run on every process."""
    import json

    worker = Path(__file__).with_name("ddp_resume_worker.py")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_addr=127.0.0.1",
           f"--master_port={_free_port()}", str(worker), str(tmp_path)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[:6000]
    seen = [json.loads((tmp_path / f"rank{rank}.json").read_text()) for rank in (0, 1)]
    assert seen[0]["files"] == seen[1]["files"] == ["state.safetensors"]
    assert (seen[0]["saves"], seen[1]["saves"]) == (2, 0)  # epoch 1, then epoch 2 after resuming; process 0 only
    a = torch.load(tmp_path / "rank0.pt", weights_only=True)
    b = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert torch.allclose(a["resumed"], a["uninterrupted"], atol=1e-6)
    assert torch.equal(a["resumed"], b["resumed"]) and torch.equal(a["uninterrupted"], b["uninterrupted"])
