"""bench/full_benchmark.py: its commands are the README's, and it reads the engine's stage times."""

from __future__ import annotations

import importlib.util
import re
import shlex
from pathlib import Path

from test_stages_common import SRC, cli, cmd, make_ws, out_text

ROOT = SRC.parent
spec = importlib.util.spec_from_file_location("full_benchmark", ROOT / "bench/full_benchmark.py")
full_benchmark = importlib.util.module_from_spec(spec)
spec.loader.exec_module(full_benchmark)


def test_the_commands_are_the_readmes():
    text = (ROOT / "README.md").read_text()
    block = re.search(r"The full benchmark is .*?```bash\n(.*?)```", text, re.S).group(1)
    readme = [shlex.split(line) for line in block.replace("\\\n", " ").splitlines() if line.strip()]
    assert readme == [shlex.split(c) for c in full_benchmark.commands()]
    assert readme[0][1:] == full_benchmark.SIMULATE and readme[1][1:] == full_benchmark.RUN


def test_stage_times_are_read_from_the_engine_output(tmp_path):
    ws = make_ws(tmp_path, {
        "ingest": {"cmd": cmd("cat", "data/interim/a.txt", "data/raw/x.txt"), "deps": ["data/raw/x.txt"], "outs": ["data/interim/a.txt"]},
        "sync": {"cmd": cmd("cat", "data/interim/b.txt", "data/interim/a.txt"), "deps": ["data/interim/a.txt"],
                 "outs": ["data/interim/b.txt"]},
    }, {}, {"data/raw/x.txt": "raw\n"})
    res = cli(ws, "run")
    assert res.exit_code == 0, out_text(res)
    seconds = full_benchmark.stage_seconds(out_text(res).splitlines())
    assert list(seconds) == ["ingest", "sync"] and all(0 <= s < 60 for s in seconds.values())


def test_both_readings_of_the_target_are_reported():
    result = full_benchmark.summary(900.0, 3500.0, {"train": 1500.0, "evaluate": 1000.0})
    assert result["run_met"] and not result["met"] and result["total_s"] == 4400.0
    lines = full_benchmark.verdict(result).splitlines()
    assert lines[1].startswith("dvrkds run evaluate: 58.3 min") and lines[1].endswith(": met")
    assert lines[2] == "simulate + dvrkds run evaluate: 73.3 min: NOT met"
    assert not full_benchmark.summary(10.0, 3601.0, {})["run_met"]


def test_the_environment_names_each_dependency_with_its_installed_version():
    import importlib.metadata

    import torch

    block = re.search(r"^dependencies = \[(.*?)^\]", (ROOT / "pyproject.toml").read_text(), re.S | re.M).group(1)
    names = [re.match(r"[A-Za-z0-9_.-]+", d).group(0) for d in re.findall(r'"([^"]+)"', block)]
    env = full_benchmark.environment()
    assert list(env["packages"]) == names
    assert env["packages"] == {n: importlib.metadata.version(n) for n in names}
    assert env["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert env["cpu_model"]
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():  # Linux: every vector flag the kernel lists, whatever line it is on
        listed = {w for w in cpuinfo.read_text().split() if w.startswith(("avx", "amx", "fma"))}
        assert set(env["cpu_vector_flags"]) == listed
