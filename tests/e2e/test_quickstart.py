"""The README's quickstart, run as written against a live `drift serve`.

The first block starts the server (terminal 1): this test starts it itself, with that
block's environment, on a free port. Every other block runs in order in one bash session
(Python blocks through the venv's interpreter), with 127.0.0.1:8000 replaced by the port.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from tests.conftest import drift_serve_process

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def quickstart_blocks() -> list[tuple[str, str]]:
    """(language, code) of every fenced block of the README's Quickstart section."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quickstart", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```(\w+)\n(.*?)```", section, flags=re.S)


def test_the_quickstart_has_a_server_block_then_commands():
    blocks = quickstart_blocks()
    assert blocks[0][0] == "sh" and "make serve" in blocks[0][1]
    assert {lang for lang, _ in blocks} == {"sh", "python"}
    assert len(blocks) >= 5


def test_the_quickstart_runs_as_written(tmp_path):
    """Every block, literally, in order; and what it shows is true: the device trains and
    is active, and compensating its held-out power-on reduces the error on every axis, by
    the stream and by the batch endpoint."""
    blocks = quickstart_blocks()
    server_block = blocks[0][1]
    token = re.search(r"DRIFT_ADMIN_TOKEN=(\S+)", server_block).group(1)
    with drift_serve_process(tmp_path, admin_token=token) as server:
        port = server["url"].rsplit(":", 1)[1]
        script = ["set -euo pipefail"]
        for lang, code in blocks[1:]:
            code = code.replace("127.0.0.1:8000", f"127.0.0.1:{port}")
            if lang == "python":
                code = f"python - <<'PY'\n{code}PY\n"
            script.append(code)
        proc = subprocess.run(
            ["bash", "-c", "\n".join(script)],
            cwd=ROOT,
            env=server["env"],  # the server's database, so that `drift keys` shares it
            capture_output=True,
            text=True,
            timeout=300,
        )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = proc.stdout
    assert re.search(r"^1 True \{'x': '\w+', 'y': '\w+'\}$", out, flags=re.M), out
    assert re.search(r'"type": ?"ready"', out) and re.search(r'"type": ?"compensated"', out)
    assert "model version: 1" in out  # drift stream's report
    # drift stream: per axis ... raw error, comp error (the last two columns)
    streamed = re.findall(r"^([xy]) .* (\S+) +(\S+)$", out, flags=re.M)
    assert {axis for axis, _, _ in streamed} == {"x", "y"}, out
    for axis, raw, comp in streamed:
        assert float(comp) < float(raw), (axis, raw, comp)
    batch = re.findall(r"^([xy]): error (\S+) mg raw, (\S+) mg compensated$", out, flags=re.M)
    assert {axis for axis, _, _ in batch} == {"x", "y"}, out
    for axis, raw, comp in batch:
        assert float(comp) < float(raw), (axis, raw, comp)
    assert out.count("axis x: serves") == 2  # drift evaluate, simulated and real
