"""Tests run in float64 (float32 is checked explicitly where it matters)."""

import jax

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
