"""The README's quickstart runs as written and is ten lines."""

from __future__ import annotations

import pathlib
import re
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def quickstart() -> str:
    text = (ROOT / "README.md").read_text()
    return re.search(r"## Quickstart\n\n```python\n(.*?)```", text, re.S).group(1)


def test_readme_quickstart_is_at_most_ten_code_lines():
    lines = [ln for ln in quickstart().splitlines() if ln.strip()]
    assert len(lines) <= 10


def test_readme_quickstart_runs_as_written(tmp_path):
    res = subprocess.run(
        [sys.executable, "-c", quickstart()],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    assert "(8, 150, 4)" in res.stdout


def test_readme_setup_commands_match_ci():
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## Set-up on a fresh machine\n\n```bash\n(.*?)```", text, re.S).group(1)
    main_job, test = [ln for ln in block.splitlines() if ln.strip()]
    ci = (ROOT / ".ci" / "run").read_text()
    assert test in ci
    install = main_job.split("&&")[0].strip()
    assert install.split("-e")[1].strip() in ci
    assert "mhekf demo" in main_job
