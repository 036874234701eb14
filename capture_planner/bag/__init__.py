"""MCAP bags in rosbag2's layout, pure Python (no rclpy): schema text, writer, reader."""

from capture_planner.bag.errors import BagCorruptError, BagError, BagNotFoundError, SchemaError
from capture_planner.bag.reader import BagMessage, BagReader, TopicInfo, summarize
from capture_planner.bag.schema import full_type_name, schema_text, type_hash
from capture_planner.bag.writer import DEFAULT_CHUNK_SIZE, BagWriter

__all__ = [
    "BagError", "BagNotFoundError", "BagCorruptError", "SchemaError", "BagMessage", "BagReader",
    "TopicInfo", "summarize", "full_type_name", "schema_text", "type_hash", "DEFAULT_CHUNK_SIZE",
    "BagWriter",
]
