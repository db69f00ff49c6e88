//! Shared transport and timing layer of the hand stack.
