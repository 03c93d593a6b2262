"""Test-wide settings.

Hypothesis deadlines are off: these machines share two cores with other jobs, so wall-clock
time per example says nothing about the code (speed is measured in benchmarks/ instead).
"""

from hypothesis import settings

settings.register_profile("ups", deadline=None, print_blob=True)
settings.load_profile("ups")
