"""The one build step pyproject.toml cannot declare: the start-up line that registers
the Gymnasium environments (see teleop/gym_registration.py; Gymnasium since 1.0 reads no
entry points). It goes to the root of site-packages with `pip install .` (build_py) and
with `pip install -e .` (editable_wheel, the unpacked wheel setuptools then zips)."""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.command.editable_wheel import editable_wheel

# The hook site runs from the .pth (one line, hence exec): a meta-path finder that answers
# once, for gymnasium, and imports nothing of ours before then.
HOOK = """\
import sys
class EndoLIFTGymHook:
    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        sys.meta_path.remove(self)
        from teleop.gym_registration import gymnasium_spec
        return gymnasium_spec()
sys.meta_path.insert(0, EndoLIFTGymHook())
"""
PTH = ("endolift_twin_gym.pth", f"import sys; exec({HOOK!r}, {{}})\n")


class BuildPyWithHook(build_py):
    def run(self):
        super().run()
        if not self.editable_mode:
            Path(self.build_lib, PTH[0]).write_text(PTH[1])


class EditableWheelWithHook(editable_wheel):
    # setuptools' own step (private, unchanged since 64) that fills the unpacked wheel; should
    # it change, tests/test_gym_env.py's fresh-interpreter tests fail on the missing hook
    def _run_build_commands(self, dist_name, unpacked_wheel, build_lib, tmp_dir):
        outputs = super()._run_build_commands(dist_name, unpacked_wheel, build_lib, tmp_dir)
        Path(unpacked_wheel, PTH[0]).write_text(PTH[1])
        return outputs


setup(cmdclass={"build_py": BuildPyWithHook, "editable_wheel": EditableWheelWithHook})
