"""rosbag2-compatible MCAP bags: :class:`BagWriter`, :class:`BagReader`, :func:`recover_bag`.

A bag is what ``ros2 bag record -s mcap`` (rosbag2 Jazzy) writes: ``DIR/metadata.yaml``
(rosbag2 metadata version 9) and ``DIR/DIR_0.mcap`` (profile ``ros2``, ``ros2msg``
schemas, ``cdr`` channels with their offered QoS). So ``ros2 bag play DIR``, Foxglove,
``rosbags`` and ``mcap-ros2-support`` open it. The modules:

* :mod:`.definitions` -- message definitions (schemas) as rosbag2 records them, type
  names, message classes, CDR bytes;
* :mod:`.qos` -- QoS profiles as recorded (``offered_qos_profiles``) and for playback;
* :mod:`.writer` -- :class:`BagWriter` on mcap's ``Writer``: bounded chunks, each on disk
  in one write with its CRC, so a killed recording keeps its whole chunks;
* :mod:`.reader` -- :class:`BagReader` on mcap's ``StreamReader`` (a truncated file yields
  its whole chunks, a chunk failing its CRC is skipped and named), :func:`recover_bag`;
* :mod:`.errors` -- :class:`BagError` and its subclasses, each naming the file.

Times are nanoseconds since the Unix epoch. Importing this package does not import rclpy.
"""

from .definitions import (SEPARATOR, cdr_bytes, message_class, message_definition,
                          type_description_hash, type_name_of)
from .errors import (BagError, BagNotFoundError, CorruptBagError, DefinitionNotFoundError,
                     MetadataError, MissingTopicsError, TruncatedBagError, TypeMismatchError)
from .qos import INFINITE_NS, QosDict, playback_qos, qos_to_dict
from .reader import BagReader, RawMessage, TopicInfo, recover_bag
from .writer import (DEFAULT_CHUNK_SIZE, DEFAULT_FLUSH_PERIOD, PROFILE, ROSBAG2_VERSION,
                     STORAGE_ID, BagWriter)

__all__ = [
    "DEFAULT_CHUNK_SIZE", "DEFAULT_FLUSH_PERIOD", "INFINITE_NS", "PROFILE", "ROSBAG2_VERSION",
    "SEPARATOR", "STORAGE_ID", "BagError", "BagNotFoundError", "BagReader", "BagWriter",
    "CorruptBagError", "DefinitionNotFoundError", "MetadataError", "MissingTopicsError",
    "QosDict", "RawMessage", "TopicInfo", "TruncatedBagError", "TypeMismatchError",
    "cdr_bytes", "message_class", "message_definition", "playback_qos", "qos_to_dict",
    "recover_bag", "type_description_hash", "type_name_of",
]
