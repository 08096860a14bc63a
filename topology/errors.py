"""Domain errors of the topology and scenario files."""


class TopologyError(ValueError):
    """A case or scenario file that cannot be used; the message is one line naming the entry."""
