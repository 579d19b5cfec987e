"""The old name of ``siu3r.infer_job`` (kept working): ``import siu3r.infer`` gives that same module object, so
patching a name on either patches both."""

import sys

from . import infer_job

sys.modules[__name__] = infer_job
