"""`ddmr conformance`: the controller-side battery a motor-board team runs against one drive."""
