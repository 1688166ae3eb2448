"""Whether the installed rosbags is the release whose internals two fast paths lean on.

mcap_chunks.py (the chunk walk over rosbags' MCAP reader) and typestore_lazy.py (the
deferred message code) use rosbags' private structures — the reader's chunk indexes, the
typestore's cache and its code generators — as they are in the pinned release
(requirements.txt).  Another release may arrange them differently, so both stand aside
there and rosbags' public paths run, which are the reference the fast paths are tested
against (test_mcap_chunks, test_typestore_lazy).
"""

from __future__ import annotations

from importlib import metadata

#: the rosbags release the fast paths were written against (requirements.txt pins it)
KNOWN_RELEASE = "0.11.9"


def _installed() -> str:
    try:
        return metadata.version("rosbags")
    except metadata.PackageNotFoundError:  # imported from a source tree: unknown release
        return ""


#: False: the fast paths return None / leave the typestore as it is
USABLE = _installed() == KNOWN_RELEASE
