"""rosbag2-compatible MCAP bags: reading, writing, and the demonstrations they carry.

- :mod:`.reader` / :mod:`.writer`: :class:`BagReader`, :class:`BagWriter` (MCAP, profile ``ros2``);
- :mod:`.schema`: message definitions, type hashes and rosbag2's QoS YAML;
- :mod:`.demonstrations`: bag <-> transitions (topics, the ``irld_ros`` ground-truth record);
- :mod:`.simulate`: a simulated person to a bag; :mod:`.estimate`: the offline estimate of a bag.
"""

from .reader import BagMessage, BagReader, TopicInfo
from .schema import Qos, canonical_type, parse_qos, playback_qos
from .writer import BagWriter

__all__ = ["BagMessage", "BagReader", "BagWriter", "Qos", "TopicInfo", "canonical_type", "parse_qos", "playback_qos"]
