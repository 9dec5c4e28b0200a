"""Message <-> core conversions (stamps in integer ns)."""

from ..core.conventions import NS_PER_S


def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def ns_to_stamp(ns: int, stamp) -> None:
    """Write integer nanoseconds into a builtin_interfaces/Time (in place)."""
    stamp.sec, stamp.nanosec = divmod(int(ns), NS_PER_S)
