//! relume-pipeline: the streaming runtime of relume, free of relighting math.
//!
//! Frames and image buffers, capture sources, demultiplexing into basis sets, stage threads joined
//! by bounded queues, back-pressure and drop policies, sinks and metrics.
