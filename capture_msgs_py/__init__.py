"""capture_msgs_py: the message layer of the capture suite.

Topic registry (:mod:`.topics`), QoS profiles (:mod:`.qos`), frame ids (:mod:`.frames`),
numpy <-> message conversions (:mod:`.convert`), diagnostics helpers (:mod:`.diagnostics`),
input validation (:mod:`.validate`) and exact CDR serialization (:mod:`.serialization`).
"""

from capture_msgs_py import diagnostics
from capture_msgs_py.convert import *  # noqa: F403
from capture_msgs_py.convert import __all__ as _convert_all
from capture_msgs_py.frames import *  # noqa: F403
from capture_msgs_py.frames import __all__ as _frames_all
from capture_msgs_py.qos import *  # noqa: F403
from capture_msgs_py.qos import __all__ as _qos_all
from capture_msgs_py.serialization import serialize_exact
from capture_msgs_py.topics import *  # noqa: F403
from capture_msgs_py.topics import __all__ as _topics_all
from capture_msgs_py.validate import *  # noqa: F403
from capture_msgs_py.validate import __all__ as _validate_all

__all__ = ["diagnostics", "serialize_exact", *_convert_all, *_frames_all, *_qos_all, *_topics_all,
           *_validate_all]
