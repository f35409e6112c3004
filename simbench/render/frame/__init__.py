"""What a frame's passes share: the vocabulary (types), the buffers they read and write, the counters
and timers, and the lists of pixels a pass selects."""
