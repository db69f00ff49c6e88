//! `bench-peer`: the second process of every `supervisor bench` case (the
//! echo of the round trips, the process running the cycle loops). Started
//! by the bench, found beside the `supervisor` binary; not for direct use.
//! The logic lives in `supervisor::bench` so it is documented and tested
//! with the bench.

fn main() -> std::process::ExitCode {
    supervisor::bench::peer_main()
}
