//! Feeding the coverage map (MODEL.md, "Cleaning coverage") as the station does from
//! telemetry at 50 Hz: the cost of one sample, at the README's clean step (3 m/min, 20 rpm,
//! 150 bar) and at the fastest sweeping (1 m/min, 30 rpm: more sweeps per sample), over a
//! 1500 m main in 10 mm cells; and the map's size.
//!
//! `cargo bench -p domain --bench coverage`

use criterion::{Criterion, criterion_group, criterion_main};
use domain::coverage::{CoverageMap, Deposit, JetHead, Sample, Span};
use std::hint::black_box;

fn map() -> CoverageMap {
    let wall = vec![
        Span { from_m: 0.0, to_m: 500.0, diameter_m: 1.2, deposit: Deposit::Sediment },
        Span { from_m: 500.0, to_m: 1000.0, diameter_m: 1.4, deposit: Deposit::Tubercles },
        Span { from_m: 1000.0, to_m: 1500.0, diameter_m: 1.2, deposit: Deposit::Sediment },
    ];
    CoverageMap::new(JetHead::default(), wall, 0.01).unwrap()
}

fn feed(c: &mut Criterion) {
    let m = map();
    println!("a 1500 m map in 10 mm cells: {} bytes", m.memory_bytes());
    for (name, v_m_min, rpm) in [("3 m/min, 20 rpm", 3.0, 20.0), ("1 m/min, 30 rpm", 1.0, 30.0)] {
        let mut m = map();
        let (mut t, mut x) = (0.0, 0.0);
        c.bench_function(&format!("coverage feed, one 50 Hz sample, {name}"), |b| {
            b.iter(|| {
                t += 0.02;
                x += v_m_min / 60.0 * 0.02;
                if x > 1499.0 {
                    x = 0.0;
                }
                m.feed(black_box(Sample { t_s: t, chainage_m: x, arm_rpm: rpm, jet_bar: 150.0 }));
            })
        });
    }
}

criterion_group!(benches, feed);
criterion_main!(benches);
