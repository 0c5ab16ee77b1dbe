use super::*;

fn s(c: &Clock) -> f64 {
    c.now().as_secs_f64()
}

#[tokio::test(start_paused = true)]
async fn a_paced_clock_without_debts_runs_at_its_speedup() {
    let c = Clock::paced(100.0);
    let idle = c.keeper();
    idle.owe(None);
    tokio::time::advance(Duration::from_millis(50)).await;
    assert!((s(&c) - 5.0).abs() < 1e-3, "{}", s(&c));
    assert_eq!(c.held_s(), 0.0);
}

#[tokio::test(start_paused = true)]
async fn a_debt_holds_the_clock_at_its_allowance_and_time_runs_on_from_there_when_paid() {
    let c = Clock::paced(100.0);
    let k = c.keeper();
    k.owe(Some(c.now())); // owes work since 0
    tokio::time::advance(Duration::from_millis(500)).await; // 50 s of free run
    assert!((s(&c) - Pace::ALLOWANCE_S).abs() < 1e-6, "held at the allowance: {}", s(&c));
    tokio::time::advance(Duration::from_millis(500)).await;
    assert!((s(&c) - Pace::ALLOWANCE_S).abs() < 1e-6, "still held: {}", s(&c));
    k.owe(None); // paid: runs on from where it stood, without the held time
    tokio::time::advance(Duration::from_millis(10)).await;
    assert!((s(&c) - (Pace::ALLOWANCE_S + 1.0)).abs() < 1e-3, "{}", s(&c));
    assert!(c.held_s() > 99.0, "{}", c.held_s());
}

#[tokio::test(start_paused = true)]
async fn a_release_unobserved_does_not_hand_out_the_held_time_and_a_dropped_keeper_holds_nothing() {
    let c = Clock::paced(10.0);
    let k = c.keeper();
    k.owe(Some(Micros(0)));
    // Nobody reads the clock while it is held; then the debt is paid.
    tokio::time::advance(Duration::from_millis(1500)).await;
    drop(k);
    assert!((s(&c) - Pace::ALLOWANCE_S).abs() < 1e-6, "{}", s(&c));
    tokio::time::advance(Duration::from_secs(1)).await;
    assert!((s(&c) - (Pace::ALLOWANCE_S + 10.0)).abs() < 1e-3, "{}", s(&c));
    // A fresh keeper reuses the slot and owes nothing until it says so.
    let k2 = c.keeper();
    tokio::time::advance(Duration::from_secs(1)).await;
    assert!((s(&c) - (Pace::ALLOWANCE_S + 20.0)).abs() < 1e-3, "{}", s(&c));
    drop(k2);
}

#[tokio::test(start_paused = true)]
async fn the_oldest_debt_rules_and_sleep_waits_for_clock_time() {
    let c = Clock::paced(100.0);
    let (a, b) = (c.keeper(), c.keeper());
    a.owe(Some(Micros::from_secs_f64(0.1)));
    b.owe(Some(Micros::from_secs_f64(0.05)));
    tokio::time::advance(Duration::from_millis(500)).await;
    assert!((s(&c) - (0.05 + Pace::ALLOWANCE_S)).abs() < 1e-6, "{}", s(&c));
    // A sleep of 1 s of clock time does not end while the clock is held.
    let sleeper = tokio::spawn(async move { c.sleep(Duration::from_secs(1)).await });
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert!(!sleeper.is_finished(), "the sleep ended on wall time, not clock time");
    b.owe(None);
    a.owe(None);
    tokio::time::timeout(Duration::from_secs(1), sleeper).await.expect("ends once time runs").unwrap();
    assert!(s(&c) >= 0.05 + Pace::ALLOWANCE_S + 1.0, "{}", s(&c));
}

/// Advance the tokio clock by `span` in steps of `step`, reading `c` at each: a process
/// that runs.
async fn run_for(c: &Clock, span: Duration, step: Duration) {
    let mut left = span;
    while !left.is_zero() {
        let d = step.min(left);
        tokio::time::advance(d).await;
        let _ = s(c);
        left -= d;
    }
}

#[tokio::test(start_paused = true)]
async fn a_debt_never_paid_holds_the_clock_for_the_hold_limit_only() {
    let c = Clock::paced(100.0);
    let k = c.keeper();
    k.owe(Some(Micros(0)));
    run_for(&c, Pace::HOLD_LIMIT - Duration::from_millis(10), Duration::from_millis(10)).await;
    assert!((s(&c) - Pace::ALLOWANCE_S).abs() < 1e-6, "{}", s(&c));
    run_for(&c, Duration::from_millis(20), Duration::from_millis(10)).await; // expires here
    tokio::time::advance(Duration::from_millis(10)).await;
    assert!((s(&c) - (Pace::ALLOWANCE_S + 1.0)).abs() < 1e-3, "{}", s(&c));
    let stats = c.pace_stats();
    assert_eq!(stats.expired, 1);
    assert_eq!(stats.stalled_s, 0.0, "{stats:?}");
}

#[tokio::test(start_paused = true)]
async fn a_process_not_scheduled_keeps_its_debts_held_and_the_stall_is_counted() {
    let c = Clock::paced(100.0);
    let k = c.keeper();
    k.owe(Some(Micros(0)));
    // Ten seconds in which nobody reads the clock: the process was not scheduled. Its
    // debt still holds (with wall time it would have expired after two seconds).
    tokio::time::advance(Duration::from_secs(10)).await;
    assert!((s(&c) - Pace::ALLOWANCE_S).abs() < 1e-6, "{}", s(&c));
    let stats = c.pace_stats();
    assert_eq!(stats.expired, 0, "{stats:?}");
    assert!((stats.stalled_s - (10.0 - Pace::STALL_GAP.as_secs_f64())).abs() < 1e-6, "{stats:?}");
    // Once it runs again, the rest of the limit is awake time: a debt never paid expires.
    run_for(&c, Pace::HOLD_LIMIT - Pace::STALL_GAP - Duration::from_millis(10), Duration::from_millis(10))
        .await;
    assert_eq!(c.pace_stats().expired, 0);
    run_for(&c, Duration::from_millis(20), Duration::from_millis(10)).await;
    assert_eq!(c.pace_stats().expired, 1);
    // Paid in time after a stall, a debt is not counted as expired and time runs on.
    k.owe(Some(c.now()));
    tokio::time::advance(Duration::from_secs(5)).await;
    let held_at = s(&c);
    k.owe(None);
    tokio::time::advance(Duration::from_millis(10)).await;
    assert!((s(&c) - (held_at + 1.0)).abs() < 1e-3, "{} after {held_at}", s(&c));
    assert_eq!(c.pace_stats().expired, 1);
}

#[tokio::test(start_paused = true)]
async fn the_pulse_keeps_a_running_process_seen_at_any_speedup() {
    // At 0.01x the simulator's 10 ms tick is a second of wall time: without the pulse a
    // running process would be counted as not scheduled between two ticks.
    let c = Clock::paced(0.01);
    let pulse = tokio::spawn(c.pulse());
    let k = c.keeper();
    k.owe(Some(c.now()));
    // (The paused clock auto-advances from one beat of the pulse to the next.)
    tokio::time::sleep(Duration::from_secs(3)).await;
    let stats = c.pace_stats();
    assert_eq!(stats.stalled_s, 0.0, "{stats:?}");
    assert_eq!(stats.expired, 1, "a debt never paid expires after 2 s of a running process: {stats:?}");
    pulse.abort();
}

#[tokio::test(start_paused = true)]
async fn an_unpaced_clock_ignores_keepers() {
    let c = Clock::new(10.0);
    let k = c.keeper();
    k.owe(Some(Micros(0)));
    tokio::time::advance(Duration::from_secs(1)).await;
    assert!((s(&c) - 10.0).abs() < 1e-3);
    assert!(!c.is_paced());
}
