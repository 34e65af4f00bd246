//! Placeholder: filled by its owner this session.
