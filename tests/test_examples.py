"""The files in examples/ stay valid: the scenes load, the sweep expands, the API script runs."""
import math
import subprocess
import sys
from pathlib import Path

from agf_net.scene import load_scene, read_toml
from agf_net.sweep import load_sweep

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _nan_free(scene):
    """The scene with NaN values (unset optional keys) replaced by a marker, so that == works."""
    return {sec: {k: "nan" if isinstance(v, float) and math.isnan(v) else v for k, v in keys.items()}
            for sec, keys in scene.items()}


def test_paper_default_scene_is_the_default():
    """The file says it shows every key with its default value: it must equal the defaults."""
    assert _nan_free(load_scene(EXAMPLES / "paper-default.toml")) == _nan_free(load_scene())
    shown = read_toml(EXAMPLES / "paper-default.toml")
    defaults = load_scene()
    assert set(shown) == set(defaults)
    for section, keys in shown.items():
        assert set(keys) == set(defaults[section]), section


def test_sweep_small_expands_to_its_grid():
    spec = load_sweep(EXAMPLES / "sweep-small.toml")
    assert len(spec["runs"]) == 9 and spec["metrics_n"] == [25, 50, 100]
    betas = sorted({r["scene"]["activity"]["beta"] for r in spec["runs"]})
    assert betas == [-1e4, 0.0, 1e4]
    assert len({r["id"] for r in spec["runs"]}) == 9  # distinct run ids


def test_python_api_example_runs():
    out = subprocess.run([sys.executable, str(EXAMPLES / "python_api.py")], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 3 and "max|F| = " in lines[0] and "n_target reached" in lines[2]


def test_readme_network_by_hand_runs():
    """The README's Python block from "a network by hand" on (the part that needs no file)."""
    text = (EXAMPLES.parent / "README.md").read_text()
    block = text.split("```python\n", 1)[1].split("```", 1)[0]
    code = block[block.index("# a network by hand"):]
    env = {}
    exec(compile(code, "README.md", "exec"), env)
    assert env["eq"].converged and env["eq"].network.diam[1] == 0.6
