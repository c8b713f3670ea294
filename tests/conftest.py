"""Tests run in float64 (float32 is checked explicitly where it matters)."""

import os

# see lqtjax/__init__.py: XLA:CPU's concurrency-optimised scheduler deadlocked the solve; set
# before jax starts its backend (also inherited by the CLI subprocesses and notebook kernels)
_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if _FLAG not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

# hypothesis profiles for tests/test_fuzz.py: LQTJAX_FUZZ=fast (default) | medium | long
try:
    import os

    from hypothesis import HealthCheck, Phase, settings

    _common = dict(derandomize=True, database=None, deadline=None, print_blob=True,
                   suppress_health_check=list(HealthCheck))
    settings.register_profile("fast", **_common)
    settings.register_profile("medium", **_common)
    settings.register_profile("long", phases=[Phase.explicit, Phase.generate], **_common)
    settings.load_profile(os.environ.get("LQTJAX_FUZZ", "fast"))
except ImportError:  # hypothesis is only needed by the fuzz suite
    pass
