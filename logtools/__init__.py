"""Tools over recorded bus logs: the log inspector (inspect) and its plots."""
