"""Test configuration.

Hypothesis draws the same examples on every run (``derandomize``): a commit that passes its
tests passes them again on a clean clone, so CI judges the change, not the draw. To look for
cases the fixed draw misses, draw new and more examples:
``pytest --hypothesis-profile explore tests/test_kinematics.py tests/test_se3.py``.
"""

from hypothesis import settings

settings.register_profile("repeatable", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=500)
settings.load_profile("repeatable")  # --hypothesis-profile, when given, is loaded after this
