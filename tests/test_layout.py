"""The architecture's one hard rule: the core imports no simulator and no Ray."""

import subprocess
import sys


def test_the_core_and_the_local_backend_import_no_simulator_and_no_ray():
    code = (
        "import sys, sime, sime.rollout, sime.loop, sime.selection, sime.storage, sime.wrappers, sime.exploration;"
        "print(sorted(m for m in ('ray', 'robosuite', 'metaworld', 'mujoco') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
