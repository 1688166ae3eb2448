"""Whether the installed rosbags is the release whose internals the fast paths lean on.

mcap_chunks.py (the chunk walk over rosbags' MCAP reader), typestore_lazy.py (the
deferred message code), bag_metadata.py (metadata.yaml read and written without ruamel)
and the MCAP writer's stage (bag_journal.py, BagWriter: records framed into the writer's
pending chunk, its chunk closer replaced) use rosbags' private structures as they are in
the pinned release (requirements.txt).  Another release may arrange them differently, so
they stand aside there and rosbags' public paths run, which are the reference the fast
paths are tested against (test_mcap_chunks, test_typestore_lazy, test_bag_metadata,
test_replay_io, test_replay_stage).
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
