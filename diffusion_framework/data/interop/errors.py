"""The one error type of import/export: bad or unsupported input, named by file / key and expectation."""
from __future__ import annotations


class InteropError(ValueError):
    """A source or destination that cannot be converted; the message names the file or key and
    what was expected. The CLI prints it as one line and exits with status 2."""
