"""Test-session setup shared by every test module.

Mesa's llvmpipe (the software OpenGL that EEVEE renders through headless) and
triton (which torch imports with ``torch._dynamo``, e.g. through
``torchvision.models``) each load their own LLVM; importing triton *after* an
EEVEE render in the same process segfaults (reproduced with
``python -c "render one EEVEE frame; import torchvision.models"``).  The suite
renders EEVEE and trains networks in one pytest process, so triton is loaded
first, here.  Separate processes (``starnav demo``, the CLI) are not affected.
"""

from __future__ import annotations

import pytest  # noqa: E402
import torchvision.models  # noqa: F401  loads torch._dynamo and triton before any EEVEE render


@pytest.fixture(params=[False, True], ids=["numpy", "compiled"])
def kernel_mode(request):
    """Runs a test with starnav.sensor.kernels off (numpy) and on (numba); numba is part of the [all] install, so its absence fails."""
    from starnav import jit

    assert jit.set_enabled(request.param) is request.param, "numba is not installed (pip install -e '.[all]')"
    yield request.param
    jit.set_enabled(None)
