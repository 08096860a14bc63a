"""Shared by every process: the message schema, key layout and (next) the Zenoh transport."""
