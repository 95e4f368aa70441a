"""Stage 2: optical flow. Sparse and dense backends behind one interface, registered by name."""

from flowavoid.flow.base import FLOW_BACKENDS, DenseFlowBackend, FlowBackend, SparseFlowBackend

__all__ = ["FLOW_BACKENDS", "FlowBackend", "DenseFlowBackend", "SparseFlowBackend"]
