//! Cost of the physics: one right-hand-side evaluation, one RK4 step at
//! h = 0.1 ms, and one 1 ms control sample (10 steps), at the paper's
//! grasp. `cargo bench -p plant`.

use criterion::{criterion_group, criterion_main, Criterion};
use hand_model::{initial_grasp, GraspSetpoints, Hand, HandParams, JointTorques};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let hand = Hand::new(HandParams::default());
    let sp = GraspSetpoints {
        kp_index: 50.0,
        kp_thumb: 12.0,
        thumb_squeeze: 2.0_f64.to_radians(),
    };
    let g = initial_grasp(&hand, &sp).expect("the paper's grasp");
    let u = JointTorques {
        index: [g.holding_torque[0], 0.0, 0.0],
        thumb: [g.holding_torque[1], 0.0],
    };
    c.bench_function("acceleration", |b| {
        b.iter(|| {
            hand.acceleration(black_box(&g.state), black_box(&u))
                .unwrap()
        })
    });
    c.bench_function("rk4_step_0.1ms", |b| {
        let mut s = g.state;
        b.iter(|| {
            hand.step_rk4(black_box(&mut s), black_box(&u), 1e-4)
                .unwrap()
        })
    });
    c.bench_function("control_sample_1ms_10_substeps", |b| {
        let mut s = g.state;
        b.iter(|| {
            hand.advance(black_box(&mut s), black_box(&u), 1e-4, 10)
                .unwrap()
        })
    });
    c.bench_function("initial_grasp", |b| {
        b.iter(|| initial_grasp(black_box(&hand), &sp).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
