"""Test-session settings shared by ``tests/`` and ``examples/``."""

import os
import tempfile

# Trainings in the suite cache their prepared frames (skills.frame_cache): in a folder of this
# session, never the user's ~/.cache.
os.environ["ROBOMATCH_CACHE"] = tempfile.mkdtemp(prefix="robomatch-test-cache-")
