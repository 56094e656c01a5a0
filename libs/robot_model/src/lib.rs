//! Robot model (being written).
