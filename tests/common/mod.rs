//! Helpers shared by integration tests.

// A global allocator is an `unsafe` trait: the counting allocator is the only unsafe
// code outside FFI.
#[allow(unsafe_code)]
pub mod counting_alloc;
