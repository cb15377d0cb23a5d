//! Synthetic depth frames of hands (being written).
