//! Feature descriptors.
