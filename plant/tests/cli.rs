//! The `plant` binary alone, before it has any peer. (The stack's
//! cross-process suite is in `tests/`; this test also makes `cargo test
//! --workspace` build the binary that suite starts.)

#[test]
fn bad_starts_are_refused_with_exit_code_2() {
    stack_tests::assert_child_refuses_bad_starts(
        std::path::Path::new(env!("CARGO_BIN_EXE_plant")),
        "plant",
    );
}
