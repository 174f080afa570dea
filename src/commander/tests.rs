//! The commander's state machine flown against an in-process vehicle: arming and takeoff,
//! prearm, the maze mission, offboard and its loss, tuning, mission checks, speed zones, the
//! onboard gains and a block-top round trip. Wall time advances with simulated time.

use super::navigator::StageKind;
use super::thread::run_actions;
use super::*;
use crate::control::Gains;
use crate::vehicle::in_process::InProcessVehicle;
use crate::vehicle::VehicleLink;
use qp_sitl::link::SitlConfig;

fn maze() -> Mission {
    crate::mission::load(concat!(env!("CARGO_MANIFEST_DIR"), "/missions/maze.json")).unwrap()
}

/// A commander and an in-process vehicle landed below the maze's start.
fn setup() -> (Commander, InProcessVehicle) {
    let m = maze();
    let params = VehicleParams::preset("crazyflie").unwrap();
    let ground = m.world.bounds.min.z;
    let home = Vector3::new(m.start.x, m.start.y, ground);
    let mut sc = SitlConfig::new(params.clone(), VehicleState::at_rest(home));
    sc.ground_height = Some(ground);
    let v = InProcessVehicle::from_config(&sc).unwrap();
    let t = Tuning::for_mission(&m, Gains::tuned(), &home);
    let c = Commander::new(&m, params, t, home, ground, Commander::file_mission(&m));
    (c, v)
}

/// Arm, take off to `z` and fly `ticks` ticks (wall time zero at the start).
fn take_off(c: &mut Commander, v: &mut InProcessVehicle, z: f64, ticks: usize) {
    let t0 = WallTime::ZERO;
    run(c, v, t0, 5);
    request(c, v, t0, Request::Arm { force: false }).unwrap();
    request(c, v, t0, Request::Takeoff { z: Some(z) }).unwrap();
    run(c, v, t0, ticks);
}

/// Run `ticks` control ticks; `now` advances with simulated time.
pub(super) fn run(
    c: &mut Commander,
    v: &mut InProcessVehicle,
    t0: WallTime,
    ticks: usize,
) -> Vec<Event> {
    let mut events = Vec::new();
    for _ in 0..ticks {
        let s = v.next_state().unwrap();
        let now = t0 + Duration::from_secs_f64(s.time.secs());
        c.vehicle_report(v.take_report());
        c.give_ranges(v.take_ranges());
        let out = c.tick(&s, now);
        // Repairs in flight run inline here (the loop runs them on its repair thread).
        for r in c.take_repair_jobs() {
            c.repair_finished(r.run());
        }
        run_actions(c, v);
        if let Some(t) = out.target {
            v.send_target(&t, s.time).unwrap();
        }
        events.extend(c.take_events());
    }
    events
}

pub(super) fn request(
    c: &mut Commander,
    v: &mut InProcessVehicle,
    t0: WallTime,
    r: Request,
) -> Result<(), Rejection> {
    let s = c.last_state.unwrap();
    let now = t0 + Duration::from_secs_f64(s.time.secs());
    let res = c.handle(r, now);
    run_actions(c, v);
    // Plans run inline here (the loop runs them on its planner thread); a request answered by
    // its plan answers with the plan's result.
    let started = c.take_started_plan();
    for job in c.take_plan_jobs() {
        c.plan_finished(job.run());
    }
    let answers = c.take_answers();
    match started {
        Some(id) if res.is_ok() => answers
            .into_iter()
            .find(|(i, _)| *i == id)
            .map_or(res, |(_, r)| r),
        _ => res,
    }
}

#[test]
fn arm_takeoff_hold_land_disarm() {
    let (mut c, mut v) = setup();
    let t0 = WallTime::ZERO;
    run(&mut c, &mut v, t0, 10);
    assert_eq!(
        request(&mut c, &mut v, t0, Request::Takeoff { z: None }),
        Err(Rejection::Temporarily("arm first".into()))
    );
    request(&mut c, &mut v, t0, Request::Arm { force: false }).unwrap();
    assert!(c.is_armed());
    request(&mut c, &mut v, t0, Request::Takeoff { z: Some(1.2) }).unwrap();
    assert_eq!(c.mode(), FlightMode::Takeoff);
    run(&mut c, &mut v, t0, 800);
    assert_eq!(c.mode(), FlightMode::Loiter);
    let s = c.last_state.unwrap();
    assert!((s.position.z - 1.2).abs() < 0.05, "{}", s.position);
    assert!(request(&mut c, &mut v, t0, Request::Disarm { force: false }).is_err());
    request(&mut c, &mut v, t0, Request::Land).unwrap();
    run(&mut c, &mut v, t0, 1500);
    assert!(!c.is_armed(), "disarmed after touchdown");
    assert!(c.last_state.unwrap().position.z < 0.01);
}

#[test]
fn prearm_fails_without_vehicle_state() {
    let (mut c, _v) = setup();
    let r = c.handle(Request::Arm { force: false }, WallTime::ZERO);
    assert!(matches!(r, Err(Rejection::Denied(_))), "{r:?}");
}

#[test]
fn file_mission_flies_the_maze_and_reaches_every_item() {
    let (mut c, mut v) = setup();
    let t0 = WallTime::ZERO;
    run(&mut c, &mut v, t0, 5);
    request(&mut c, &mut v, t0, Request::Arm { force: false }).unwrap();
    request(&mut c, &mut v, t0, Request::MissionStart { first: None }).unwrap();
    let mut reached = Vec::new();
    let world = maze().world;
    let mut min_clear = f64::INFINITY;
    for _ in 0..60 {
        for e in run(&mut c, &mut v, t0, 100) {
            if let Event::ItemReached(s) = e {
                reached.push(s);
            }
        }
        let p = c.last_state.unwrap().position;
        if p.z > 0.5 {
            min_clear = min_clear.min(world.clearance(&p));
        }
        if !c.is_armed() {
            break;
        }
    }
    let n = c.mission.len() as u16;
    assert_eq!(reached, (0..n).collect::<Vec<_>>());
    assert!(!c.is_armed());
    let g = maze().goal;
    let p = c.last_state.unwrap().position;
    assert!((p.xy() - g.xy()).norm() < 0.1, "landed at {p}, goal {g}");
    assert!(min_clear > 0.25, "clearance {min_clear}");
}

#[test]
fn offboard_needs_a_stream_and_loss_holds_then_lands() {
    let (mut c, mut v) = setup();
    let t0 = WallTime::ZERO;
    take_off(&mut c, &mut v, 1.0, 600);
    assert!(request(&mut c, &mut v, t0, Request::SetMode(FlightMode::Offboard)).is_err());
    let home = c.home();
    let sp = OffboardSetpoint {
        pos: Some(Vector3::new(home.x + 0.5, home.y, 1.3)),
        vel: None,
        acc: None,
        yaw: None,
    };
    for _ in 0..5 {
        request(&mut c, &mut v, t0, Request::Offboard(sp)).unwrap();
        run(&mut c, &mut v, t0, 10);
    }
    request(&mut c, &mut v, t0, Request::SetMode(FlightMode::Offboard)).unwrap();
    for _ in 0..300 {
        request(&mut c, &mut v, t0, Request::Offboard(sp)).unwrap();
        run(&mut c, &mut v, t0, 1);
    }
    let p = c.last_state.unwrap().position;
    assert!((p - sp.pos.unwrap()).norm() < 0.05, "{p}");
    // Stop streaming: hold after COM_OF_LOSS_T, then land and disarm.
    run(&mut c, &mut v, t0, 150);
    assert_eq!(c.mode(), FlightMode::Loiter);
    run(&mut c, &mut v, t0, 2500);
    assert!(!c.is_armed());
}

#[test]
fn controller_switches_only_while_disarmed() {
    use crate::control::ControllerKind;
    let (mut c, mut v) = setup();
    let t0 = WallTime::ZERO;
    run(&mut c, &mut v, t0, 5);
    let mut t = *c.tuning();
    t.controller = ControllerKind::Indi;
    request(&mut c, &mut v, t0, Request::Tune(t)).unwrap();
    assert_eq!(c.ctrl.kind(), ControllerKind::Indi);
    assert_eq!(c.tuning().controller, ControllerKind::Indi);
    request(&mut c, &mut v, t0, Request::Arm { force: false }).unwrap();
    t.controller = ControllerKind::Pid;
    let r = request(&mut c, &mut v, t0, Request::Tune(t));
    assert!(
        matches!(r, Err(Rejection::Temporarily(ref m)) if m.contains("armed")),
        "{r:?}"
    );
    assert_eq!(c.ctrl.kind(), ControllerKind::Indi);
    assert_eq!(c.tuning().controller, ControllerKind::Indi);
    // The chosen controller flies: take off with INDI (on the harness's IMU) and hold.
    request(&mut c, &mut v, t0, Request::Takeoff { z: Some(1.0) }).unwrap();
    for _ in 0..800 {
        let s = v.next_state().unwrap();
        let now = t0 + Duration::from_secs_f64(s.time.secs());
        c.vehicle_report(v.take_report());
        if let Some(imu) = v.imu() {
            c.observe_imu(&imu);
        }
        let out = c.tick(&s, now);
        run_actions(&mut c, &mut v);
        if let Some(t) = out.target {
            v.send_target(&t, s.time).unwrap();
        }
    }
    assert_eq!(c.mode(), FlightMode::Loiter);
    let s = c.last_state.unwrap();
    assert!((s.position.z - 1.0).abs() < 0.05, "{}", s.position);
}

#[test]
fn tuning_is_validated_and_live() {
    let (mut c, _v) = setup();
    let mut t = *c.tuning();
    t.gains.kp.x = 12.0;
    c.handle(Request::Tune(t), WallTime::ZERO).unwrap();
    assert_eq!(c.ctrl.se3_gains().unwrap().kp.x, 12.0);
    t.max_speed = -1.0;
    assert!(c.handle(Request::Tune(t), WallTime::ZERO).is_err());
    assert_eq!(c.tuning().gains.kp.x, 12.0);
}

#[test]
fn a_waypoint_in_a_block_is_refused_and_the_old_mission_kept() {
    let (mut c, _v) = setup();
    let old = c.mission.clone();
    let m = maze();
    let b = m.world.blocks[0];
    let inside = (b.min + b.max) / 2.0;
    let bad = vec![MissionStep {
        seq: 0,
        item: NavItem::waypoint(inside),
    }];
    assert!(c.handle(Request::SetMission(bad), WallTime::ZERO).is_err());
    assert_eq!(c.mission, old);
}

/// DO_CHANGE_SPEED between waypoints: one flight stage (no stop at the change), the legs
/// after it at the new speed, every item reached in order.
#[test]
fn a_speed_change_does_not_stop_the_vehicle() {
    let (mut c, mut v) = setup();
    let m = maze();
    let plan = c.map.grid.plan(&m.world, m.start, m.goal).unwrap();
    let a = plan.waypoints[plan.waypoints.len() / 2];
    let slow = 0.3;
    let steps = MissionStep::numbered(vec![
        NavItem::Takeoff { z: Some(m.start.z) },
        NavItem::waypoint(a),
        NavItem::ChangeSpeed { speed: slow },
        NavItem::waypoint(m.goal),
        NavItem::Land { xy: None },
    ]);
    let t0 = WallTime::ZERO;
    run(&mut c, &mut v, t0, 5);
    request(&mut c, &mut v, t0, Request::SetMission(steps.clone())).unwrap();
    let kinds: Vec<StageKind> = c
        .nav()
        .mission(&c.start(), &steps)
        .unwrap()
        .iter()
        .map(|s| s.kind)
        .collect();
    assert_eq!(
        kinds,
        [StageKind::Climb, StageKind::Fly, StageKind::Descend],
        "waypoints on both sides of the speed change are one stage"
    );
    request(&mut c, &mut v, t0, Request::Arm { force: false }).unwrap();
    request(&mut c, &mut v, t0, Request::MissionStart { first: None }).unwrap();
    let mut reached = Vec::new();
    // (time, speed, last item reached) of every tick.
    let mut log: Vec<(f64, f64, Option<u16>)> = Vec::new();
    for _ in 0..9000 {
        for e in run(&mut c, &mut v, t0, 1) {
            if let Event::ItemReached(s) = e {
                reached.push(s);
            }
        }
        let s = v.truth().unwrap();
        log.push((s.time.secs(), s.velocity.norm(), reached.last().copied()));
        if !c.is_armed() {
            break;
        }
    }
    assert_eq!(reached, [0, 1, 2, 3, 4]);
    let fast = c.tuning().max_speed;
    let zone = |item: u16| log.iter().filter(move |l| l.2 == Some(item));
    let v_fast = zone(0).map(|l| l.1).fold(0.0, f64::max);
    let v_slow = zone(2).map(|l| l.1).fold(0.0, f64::max);
    assert!(
        v_fast > 0.8 * fast,
        "first leg at cruise speed: {v_fast:.3} m/s"
    );
    assert!(
        v_slow <= slow * 1.15,
        "after the change ≤ {slow}: {v_slow:.3} m/s"
    );
    assert!(v_slow >= slow * 0.8, "and at about it: {v_slow:.3} m/s");
    // At the change (item 1 and 2 reached at the same waypoint) the vehicle keeps moving.
    let t_a = zone(1).chain(zone(2)).next().unwrap().0;
    let v_min = log
        .iter()
        .filter(|l| (l.0 - t_a).abs() < 0.5)
        .map(|l| l.1)
        .fold(f64::INFINITY, f64::min);
    eprintln!(
        "speed change: fast leg {v_fast:.3}, slow leg {v_slow:.3}, at the change {v_min:.3} m/s"
    );
    assert!(
        v_min > 0.5 * slow,
        "no stop at the speed change: {v_min:.3} m/s"
    );
}

/// A GCS change of the onboard gains reaches the vehicle; one its attitude loop could not
/// stand is refused before anything is sent.
#[test]
fn attitude_gains_reach_the_vehicle_and_unstable_ones_are_refused() {
    let (mut c, mut v) = setup();
    let t0 = WallTime::ZERO;
    run(&mut c, &mut v, t0, 5);
    let start = c.tuning().attitude;
    assert!(v.attitude_gains().unwrap().same_as(&start));
    let mut t = *c.tuning();
    t.attitude.kp_rate[0] = 0.6 * start.kp_rate[0];
    request(&mut c, &mut v, t0, Request::Tune(t)).unwrap();
    run(&mut c, &mut v, t0, 3);
    let on_vehicle = v.attitude_gains().unwrap();
    assert_eq!(on_vehicle.kp_rate[0] as f32, t.attitude.kp_rate[0] as f32);
    assert_eq!(on_vehicle.kp_rate[1], start.kp_rate[1]);
    assert!(c.tuning().attitude.same_as(&t.attitude));
    let mut bad = *c.tuning();
    bad.attitude.kd_rate = [0.0; 3];
    bad.attitude.kp_rate = [2000.0; 3];
    assert!(matches!(
        request(&mut c, &mut v, t0, Request::Tune(bad)),
        Err(Rejection::Denied(_))
    ));
    run(&mut c, &mut v, t0, 3);
    assert_eq!(
        v.attitude_gains().unwrap().kp_rate[0] as f32,
        t.attitude.kp_rate[0] as f32
    );
    assert_eq!(
        c.tuning().attitude.kd_rate,
        start.kd_rate,
        "the refused tuning is not applied"
    );
}

/// The vehicle reports its gains through PARAM_VALUE: float32, rate limits in deg/s. What
/// comes back from that round trip is the commander's own tuning — no adoption, no event —
/// while a value the vehicle really changed is adopted and told.
#[test]
fn gains_back_from_the_wire_are_the_same_gains_and_a_real_change_is_adopted() {
    let (mut c, _) = setup();
    let mine = c.tuning().attitude;
    let mut wire = mine;
    for p in qp_wire::gains::ATTITUDE_PARAMS {
        // What the parameter protocol gives back: the value in wire units (deg/s for rate
        // limits) through float32, stored again in the vehicle's units.
        p.put(&mut wire, p.get(&mine) as f32 as f64);
    }
    assert_ne!(wire, mine, "the round trip changes bits");
    c.take_events();
    c.vehicle_gains(Some(wire), 0, &[]);
    assert!(
        !c.take_events()
            .iter()
            .any(|e| matches!(e, Event::AttitudeGains(_))),
        "a wire round trip is no change"
    );
    assert_eq!(c.tuning().attitude, mine);
    // A small gain changed by the vehicle (a D of 0.01 by 5·10^-7, hundreds of float32
    // steps there) is a change.
    let mut changed = mine;
    changed.kd_rate[2] = 0.010_000_5;
    let mut small = mine;
    small.kd_rate[2] = 0.01;
    c.vehicle_gains(Some(small), 0, &[]);
    c.take_events();
    c.vehicle_gains(Some(changed), 0, &[]);
    assert!(c
        .take_events()
        .iter()
        .any(|e| matches!(e, Event::AttitudeGains(g) if g.kd_rate[2] == 0.010_000_5)));
    assert_eq!(c.tuning().attitude.kd_rate[2], 0.010_000_5);
}

/// Home on a block top: the vehicle takes off from the block, lands beside it on the floor
/// (not in mid-air at the block's height), takes off again and returns to land on the block.
#[test]
fn takes_off_from_and_returns_to_a_block_top_landing_on_the_floor_between() {
    // Several mocap-noise seeds: resting on the top is measured just above or below it.
    for seed in 0..6 {
        block_top_round_trip(seed);
    }
}

fn block_top_round_trip(seed: u64) {
    let m = crate::mission::parse(
        r#"{"bounds": {"extents": [0, 6, 0, 4, 0, 3]},
            "blocks": [{"extents": [1, 2, 1, 3, 0, 1]}],
            "start": [1.5, 2.0, 1.6], "goal": [4.5, 2.0, 1.6]}"#,
        std::path::Path::new("table.json"),
    )
    .unwrap();
    let params = VehicleParams::preset("crazyflie").unwrap();
    let floor = m.world.bounds.min.z;
    let home = Vector3::new(m.start.x, m.start.y, m.world.surface_below(&m.start));
    assert_eq!(home.z, 1.0, "home is the table top");
    let mut sc = SitlConfig::new(params.clone(), VehicleState::at_rest(home));
    sc.ground_height = Some(floor);
    sc.platforms = m.world.platforms();
    sc.harness.seed = seed;
    let mut v = InProcessVehicle::from_config(&sc).unwrap();
    let t = Tuning::for_mission(&m, Gains::tuned(), &home);
    let mut c = Commander::new(&m, params, t, home, floor, Commander::file_mission(&m));
    let t0 = WallTime::ZERO;
    let fly_until_disarmed = |c: &mut Commander, v: &mut InProcessVehicle| {
        for _ in 0..40 {
            run(c, v, t0, 100);
            if !c.is_armed() {
                return;
            }
        }
        panic!("still armed at {}", c.last_state.unwrap().position);
    };
    run(&mut c, &mut v, t0, 20);
    assert!(
        (v.truth().unwrap().position.z - 1.0).abs() < 1e-9,
        "resting on the table"
    );
    // Out to the goal over the floor and land there.
    let out = vec![
        MissionStep {
            seq: 0,
            item: NavItem::Takeoff { z: None },
        },
        MissionStep {
            seq: 1,
            item: NavItem::waypoint(m.goal),
        },
        MissionStep {
            seq: 2,
            item: NavItem::Land { xy: None },
        },
    ];
    request(&mut c, &mut v, t0, Request::SetMission(out)).unwrap();
    request(&mut c, &mut v, t0, Request::Arm { force: false }).unwrap();
    request(&mut c, &mut v, t0, Request::MissionStart { first: Some(0) }).unwrap();
    fly_until_disarmed(&mut c, &mut v);
    let p = v.truth().unwrap().position;
    assert!((p.xy() - m.goal.xy()).norm() < 0.1, "landed at {p}");
    assert!(
        (p.z - floor).abs() < 1e-9,
        "on the floor beside the table: {p}"
    );
    // Back home: takeoff, return to launch, land on the table.
    let back = vec![
        MissionStep {
            seq: 0,
            item: NavItem::Takeoff { z: Some(1.6) },
        },
        MissionStep {
            seq: 1,
            item: NavItem::ReturnToLaunch,
        },
    ];
    request(&mut c, &mut v, t0, Request::SetMission(back)).unwrap();
    request(&mut c, &mut v, t0, Request::Arm { force: false }).unwrap();
    request(&mut c, &mut v, t0, Request::MissionStart { first: Some(0) }).unwrap();
    fly_until_disarmed(&mut c, &mut v);
    let p = v.truth().unwrap().position;
    assert!(
        (p.xy() - home.xy()).norm() < 0.1,
        "landed at {p}, home {home}"
    );
    assert!((p.z - 1.0).abs() < 1e-9, "on the table top again: {p}");
}

/// A commander and an in-process vehicle below the maze's start, the vehicle built by `edit`.
fn setup_with(edit: impl FnOnce(&mut SitlConfig)) -> (Commander, InProcessVehicle) {
    let (c, _) = setup();
    let m = maze();
    let ground = m.world.bounds.min.z;
    let home = Vector3::new(m.start.x, m.start.y, ground);
    let params = VehicleParams::preset("crazyflie").unwrap();
    let mut sc = SitlConfig::new(params, VehicleState::at_rest(home));
    sc.ground_height = Some(ground);
    edit(&mut sc);
    (c, InProcessVehicle::from_config(&sc).unwrap())
}

/// Arm the landed vehicle and start its onboard mission (both accepted).
pub(super) fn arm_and_start(c: &mut Commander, v: &mut InProcessVehicle) {
    request(c, v, WallTime::ZERO, Request::Arm { force: false }).unwrap();
    request(c, v, WallTime::ZERO, Request::MissionStart { first: None }).unwrap();
}

pub(super) fn texts(events: &[Event]) -> Vec<String> {
    events
        .iter()
        .filter_map(|e| match e {
            Event::Text(_, t) => Some(t.clone()),
            _ => None,
        })
        .collect()
}

pub(super) fn reached(events: &[Event]) -> Vec<u16> {
    events
        .iter()
        .filter_map(|e| match e {
            Event::ItemReached(s) => Some(*s),
            _ => None,
        })
        .collect()
}

/// Item 1 of issue 16: while a plan is being made the loop keeps sending setpoints (the
/// vehicle holds, its watchdog never acts), nothing is reached, and the plan, once back, is
/// flown and answers the request.
#[test]
fn the_vehicle_holds_on_its_setpoints_while_the_mission_is_planned() {
    let (mut c, mut v) = setup();
    let t0 = WallTime::ZERO;
    take_off(&mut c, &mut v, 1.2, 800);
    assert_eq!(c.mode(), FlightMode::Loiter);
    let hold = c.last_state.unwrap().position;
    let now = t0 + Duration::from_secs_f64(c.last_state.unwrap().time.secs());
    c.handle(Request::MissionStart { first: Some(1) }, now)
        .unwrap();
    let id = c.take_started_plan().expect("a plan was started");
    let mut jobs = c.take_plan_jobs();
    assert_eq!(jobs.len(), 1);
    assert_eq!(
        c.mode(),
        FlightMode::Mission,
        "the mode switches at once, as PX4's"
    );
    // A repeated MISSION_START while planning is turned away, not planned twice.
    assert!(matches!(
        c.handle(Request::MissionStart { first: None }, now),
        Err(Rejection::Temporarily(_))
    ));
    // Five seconds of planning: a setpoint every tick, the vehicle where it was.
    let mut events = Vec::new();
    for _ in 0..500 {
        let s = v.next_state().unwrap();
        let out = c.tick(&s, t0 + Duration::from_secs_f64(s.time.secs()));
        c.vehicle_report(v.take_report());
        let target = out.target.expect("a setpoint every tick while planning");
        v.send_target(&target, s.time).unwrap();
        assert!(
            (s.position - hold).norm() < 0.05,
            "{} vs {hold}",
            s.position
        );
        events.extend(c.take_events());
    }
    assert!(reached(&events).is_empty(), "{events:?}");
    assert!(
        !texts(&events).iter().any(|t| t.starts_with("vehicle:")),
        "the vehicle's watchdog never acted: {events:?}"
    );
    assert!(c.take_answers().is_empty(), "the answer waits for the plan");
    c.plan_finished(jobs.remove(0).run());
    assert_eq!(c.take_answers(), vec![(id, Ok(()))]);
    let events = run(&mut c, &mut v, t0, 6000);
    let n = c.mission.len() as u16;
    assert_eq!(
        reached(&events),
        (1..n).collect::<Vec<_>>(),
        "{:?}",
        texts(&events)
    );
}

#[test]
fn a_mode_change_cancels_planning_and_a_late_plan_is_not_flown() {
    let (mut c, mut v) = setup();
    let t0 = WallTime::ZERO;
    take_off(&mut c, &mut v, 1.2, 800);
    let home = c.home();
    c.handle(
        Request::Reposition {
            target: [Some(home.x + 1.0), None, None],
        },
        t0,
    )
    .unwrap();
    let id = c.take_started_plan().unwrap();
    let job = c.take_plan_jobs().remove(0);
    c.handle(Request::SetMode(FlightMode::Loiter), t0).unwrap();
    let answers = c.take_answers();
    assert!(
        matches!(&answers[..], [(i, Err(Rejection::Cancelled(_)))] if *i == id),
        "{answers:?}"
    );
    assert!(texts(&c.take_events())
        .iter()
        .any(|t| t.contains("planning cancelled")));
    c.plan_finished(job.run());
    assert!(c.take_answers().is_empty());
    let before = c.last_state.unwrap().position;
    run(&mut c, &mut v, t0, 300);
    let after = c.last_state.unwrap().position;
    assert!((after - before).norm() < 0.05, "held: {before} → {after}");
}

/// Items 2 and 3 of issue 16: the vehicle's motors fail mid-mission. The autopilot sees the
/// vehicle disarm (its own report), says so, stops tracking, and reports nothing more reached.
#[test]
fn motors_cut_mid_mission_disarm_the_commander_and_nothing_more_is_reached() {
    let (mut c, mut v) = setup_with(|sc| sc.harness.motor_cut_at = Some(6.0));
    let t0 = WallTime::ZERO;
    run(&mut c, &mut v, t0, 5);
    request(&mut c, &mut v, t0, Request::Arm { force: false }).unwrap();
    request(&mut c, &mut v, t0, Request::MissionStart { first: None }).unwrap();
    let mut events = Vec::new();
    let mut cut_at = None;
    for _ in 0..2000 {
        let e = run(&mut c, &mut v, t0, 1);
        if cut_at.is_none()
            && texts(&e)
                .iter()
                .any(|t| t.starts_with("Disarmed by the vehicle"))
        {
            cut_at = Some(events.len());
        }
        events.extend(e);
    }
    let cut = cut_at.expect("the commander noticed the vehicle disarm");
    let t = texts(&events);
    assert!(
        t.iter()
            .any(|t| t == "vehicle: motor failure: motors cut, disarmed"),
        "{t:?}"
    );
    assert!(
        t.iter()
            .any(|t| t.contains("Disarmed by the vehicle (motor failure")
                && t.contains("mission paused")),
        "{t:?}"
    );
    assert!(reached(&events[cut..]).is_empty(), "{events:?}");
    assert!(reached(&events).len() < c.mission.len());
    assert!(!c.is_armed());
    let snap = c.snapshot(t0 + Duration::from_secs(20));
    assert!(!snap.armed && !snap.mission_active && !snap.mission_finished);
    assert!(snap.failsafe);
    // Nothing is tracked with the motors off: no setpoint goes out.
    let s = v.next_state().unwrap();
    assert_eq!(c.tick(&s, t0 + Duration::from_secs(20)).target, None);
    assert!(s.position.z < 0.05, "fell to the floor: {}", s.position);
}

/// Item 2 of issue 16: a vehicle too weak to climb (40 % of its thrust, the controller not
/// knowing) never reaches the takeoff altitude: nothing is reported reached, the tracking
/// failsafe says why and puts it down.
#[test]
fn a_vehicle_too_weak_to_climb_reaches_nothing_and_the_failsafe_says_why() {
    let (mut c, mut v) = setup_with(|sc| sc.params.k_thrust *= 0.4);
    let t0 = WallTime::ZERO;
    run(&mut c, &mut v, t0, 5);
    request(&mut c, &mut v, t0, Request::Arm { force: false }).unwrap();
    request(&mut c, &mut v, t0, Request::MissionStart { first: None }).unwrap();
    let events = run(&mut c, &mut v, t0, 3000);
    assert!(reached(&events).is_empty(), "{events:?}");
    let t = texts(&events);
    assert!(
        t.iter().any(
            |t| t.starts_with("Failsafe: the vehicle cannot follow its trajectory")
                && t.contains("mission paused at item 0")
                && t.ends_with("landing")
        ),
        "{t:?}"
    );
    assert!(!t.iter().any(|t| t.contains("mission finished")), "{t:?}");
    assert!(!c.is_armed(), "put down and disarmed");
}

// ---------------------------------------------------------------------------------------------
// The commands of an ordinary GroundControl plan (issue 16 item 7)
// ---------------------------------------------------------------------------------------------

/// One tick of a flight: the vehicle's true state and what was reached in that tick.
struct Tick {
    state: VehicleState,
    reached: Vec<u16>,
}

/// Upload `steps`, arm, start, and fly until disarmed (at most `max_s` simulated seconds).
fn fly_steps(
    c: &mut Commander,
    v: &mut InProcessVehicle,
    steps: Vec<MissionStep>,
    max_s: f64,
) -> Vec<Tick> {
    let t0 = WallTime::ZERO;
    run(c, v, t0, 5);
    request(c, v, t0, Request::SetMission(steps)).unwrap();
    request(c, v, t0, Request::Arm { force: false }).unwrap();
    request(c, v, t0, Request::MissionStart { first: None }).unwrap();
    let mut log = Vec::new();
    for _ in 0..(max_s * 100.0) as usize {
        let events = run(c, v, t0, 1);
        log.push(Tick {
            state: v.truth().unwrap(),
            reached: reached(&events),
        });
        if !c.is_armed() {
            break;
        }
    }
    log
}

fn all_reached(log: &[Tick]) -> Vec<u16> {
    log.iter().flat_map(|t| t.reached.iter().copied()).collect()
}

/// Time of the `n`-th (0-based) reached event of item `seq`.
fn reached_at(log: &[Tick], seq: u16, n: usize) -> f64 {
    log.iter()
        .filter(|t| t.reached.contains(&seq))
        .nth(n)
        .map(|t| t.state.time.secs())
        .unwrap_or_else(|| panic!("item {seq} reached fewer than {} times", n + 1))
}

fn yaw_of(s: &VehicleState) -> f64 {
    s.attitude.euler_angles().2
}

/// NAV_LOITER_TIME: the vehicle flies there, is reached there, holds there for the time, and
/// only then goes on.
#[test]
fn a_timed_loiter_holds_its_time_there_then_goes_on() {
    let (mut c, mut v) = setup();
    let m = maze();
    let plan = c.map.grid.plan(&m.world, m.start, m.goal).unwrap();
    let a = plan.waypoints[plan.waypoints.len() / 2];
    let steps = MissionStep::numbered(vec![
        NavItem::Takeoff { z: Some(m.start.z) },
        NavItem::Loiter {
            pos: Some(a),
            time_s: Some(3.0),
            yaw: None,
        },
        NavItem::waypoint(m.goal),
        NavItem::Land { xy: None },
    ]);
    let log = fly_steps(&mut c, &mut v, steps, 90.0);
    assert_eq!(all_reached(&log), [0, 1, 2, 3]);
    let near = |t: &Tick| (t.state.position - a).norm() <= c.tuning().acceptance_radius;
    let arrived = log.iter().find(|t| near(t)).unwrap().state.time.secs();
    let done = reached_at(&log, 1, 0);
    let left = log
        .iter()
        .find(|t| t.state.time.secs() > arrived && !near(t))
        .map(|t| t.state.time.secs())
        .unwrap();
    eprintln!("loiter: arrived {arrived:.2} s, reached {done:.2} s, left {left:.2} s");
    // PX4's rule: a timed loiter is reached when its time is over, counted from arrival.
    // (Counted from the arrival at the end of the reference: the vehicle is inside the radius
    // a little before, while it still slows down.)
    assert!(
        done - arrived >= 3.0 && done - arrived < 4.5,
        "held {:.2} s",
        done - arrived
    );
    assert!(left >= done, "there until reached");
    assert!(left - done < 1.0, "then went on");
}

/// NAV_DELAY waits where the vehicle is; CONDITION_YAW turns it on the spot to an absolute
/// heading, then by a relative one; DO_JUMP repeats the relative turn; each is reached only
/// when done (a turn: when the vehicle's heading is there).
#[test]
fn delay_turns_and_a_jump_are_flown_in_order() {
    use std::f64::consts::{FRAC_PI_2, PI};
    let (mut c, mut v) = setup();
    let m = maze();
    let steps = MissionStep::numbered(vec![
        NavItem::Takeoff { z: Some(m.start.z) },
        NavItem::Delay { s: 2.0 },
        NavItem::Yaw {
            yaw: FRAC_PI_2,
            relative: false,
            rate: None,
        },
        NavItem::Yaw {
            yaw: -FRAC_PI_2,
            relative: true,
            rate: None,
        },
        NavItem::Jump {
            target: 3,
            repeat: 1,
        },
        NavItem::Land { xy: None },
    ]);
    let log = fly_steps(&mut c, &mut v, steps, 60.0);
    assert_eq!(
        all_reached(&log),
        [0, 1, 3 - 1, 3, 3, 5],
        "the jump repeats item 3 once"
    );
    let (t0, t1) = (reached_at(&log, 0, 0), reached_at(&log, 1, 0));
    assert!(
        t1 - t0 >= 2.0 && t1 - t0 < 2.5,
        "the delay: {:.2} s",
        t1 - t0
    );
    let at = |t: f64| log.iter().find(|k| k.state.time.secs() >= t).unwrap();
    let tol = super::navigator::YAW_ACCEPTANCE;
    let err = |t: f64, want: f64| qp_wire::frames::wrap_pi(yaw_of(&at(t).state) - want).abs();
    let t2 = reached_at(&log, 2, 0);
    assert!(err(t2, FRAC_PI_2) <= tol, "facing north at item 2");
    let (t3a, t3b) = (reached_at(&log, 3, 0), reached_at(&log, 3, 1));
    assert!(err(t3a, 0.0) <= tol, "then east");
    assert!(err(t3b, -FRAC_PI_2) <= tol, "then south");
    // 90° at 45°/s: about two seconds per turn.
    assert!(t3a - t2 >= 1.9 && t3b - t3a >= 1.9, "{t2} {t3a} {t3b}");
    // All on the spot.
    let p = at(t0).state.position;
    let drift = log
        .iter()
        .filter(|k| (t0..=t3b).contains(&k.state.time.secs()))
        .map(|k| (k.state.position - p).norm())
        .fold(0.0, f64::max);
    assert!(drift < 0.05, "stayed put: {drift:.3} m");
    assert!(!c.is_armed(), "landed");
    let _ = PI;
}

/// DO_SET_ROI_LOCATION: from the item on the vehicle faces the point wherever it flies (after
/// the turn to it, at the yaw-rate limit), until DO_SET_ROI_NONE.
#[test]
fn the_heading_follows_the_region_of_interest_while_it_is_set() {
    let (mut c, mut v) = setup();
    let m = maze();
    let b = m.world.bounds;
    let roi = Vector3::new(b.max.x + 3.0, b.min.y - 2.0, 0.0);
    let steps = MissionStep::numbered(vec![
        NavItem::Takeoff { z: Some(m.start.z) },
        NavItem::Roi { at: Some(roi) },
        NavItem::waypoint(m.goal),
        NavItem::Roi { at: None },
        NavItem::Land { xy: None },
    ]);
    let log = fly_steps(&mut c, &mut v, steps, 90.0);
    assert_eq!(all_reached(&log), [0, 1, 2, 3, 4]);
    let (t_on, t_off) = (reached_at(&log, 1, 0), reached_at(&log, 3, 0));
    let mut worst: f64 = 0.0;
    let mut n = 0;
    for k in &log {
        let t = k.state.time.secs();
        // The turn to it: at most 180° at 45°/s.
        if t < t_on + 4.5 || t > t_off {
            continue;
        }
        let d = roi - k.state.position;
        let e = qp_wire::frames::wrap_pi(yaw_of(&k.state) - d.y.atan2(d.x)).abs();
        worst = worst.max(e);
        n += 1;
    }
    eprintln!("ROI: {n} ticks, worst {:.2}°", worst.to_degrees());
    assert!(n > 500, "{n} ticks with the ROI set");
    assert!(
        worst.to_degrees() < 5.0,
        "heading off the ROI by {:.2}°",
        worst.to_degrees()
    );
}

#[test]
fn jumps_unroll_with_their_repeat_counts_and_bad_ones_are_refused() {
    use super::navigator::unroll;
    let wp = NavItem::waypoint(Vector3::new(1.0, 1.0, 1.0));
    let steps = MissionStep::numbered(vec![
        NavItem::Takeoff { z: None },
        wp,
        wp,
        NavItem::Jump {
            target: 1,
            repeat: 2,
        },
        wp,
    ]);
    let seqs = |s: Vec<MissionStep>| s.iter().map(|m| m.seq).collect::<Vec<_>>();
    assert_eq!(seqs(unroll(&steps, 0).unwrap()), [0, 1, 2, 1, 2, 1, 2, 4]);
    // Started past the loop's top, the jump still goes back to it.
    assert_eq!(seqs(unroll(&steps, 2).unwrap()), [2, 1, 2, 1, 2, 4]);
    let mut bad = steps.clone();
    bad[3].item = NavItem::Jump {
        target: 9,
        repeat: 1,
    };
    assert!(unroll(&bad, 0).unwrap_err().contains("item 9"));
    // Nested loops that unroll past the cap are refused, not flown for ever.
    let mut big = steps.clone();
    big[3].item = NavItem::Jump {
        target: 1,
        repeat: u16::MAX,
    };
    big.push(MissionStep {
        seq: 5,
        item: NavItem::Jump {
            target: 1,
            repeat: u16::MAX,
        },
    });
    assert!(unroll(&big, 0).unwrap_err().contains("more than"));
    let (c, _v) = setup();
    assert!(c.check_mission(&big).is_err());
}

/// QGroundControl's own PX4 multicopter test plan (tests/fixtures/qgc/, provenance in
/// PROVENANCE.md) over the 6.2 km field made for it, read and checked as `quadpilot upload
/// --terrain-amsl` and the vehicle's mission service read and check it, flown in lockstep: every
/// item reached in order and only there, the 30 s loiter held, the heading on the region of
/// interest from its item on (after each turn to it), the buildings never touched.
#[test]
fn qgcs_multirotor_plan_flies_end_to_end_over_its_field() {
    use crate::gcs::mission_items::{to_steps, ItemContext};
    use crate::plan_formats::{load_items, ExportOptions};
    let root = env!("CARGO_MANIFEST_DIR");
    let m = crate::mission::load(format!("{root}/tests/fixtures/field/field_6km.json")).unwrap();
    let (_, mut plan) = load_items(
        std::path::Path::new(&format!(
            "{root}/tests/fixtures/qgc/PX4SITL-PX4-MultiRotor.plan"
        )),
        &ExportOptions::default(),
    )
    .unwrap();
    let ground = m.world.bounds.min.z;
    let home = Vector3::new(0.0, 0.0, ground);
    let params = VehicleParams::preset("crazyflie").unwrap();
    let mut t = Tuning::for_mission(&m, Gains::tuned(), &home);
    // An outdoor flight: the GCS raises MPC_XY_VEL_MAX to its maximum (the plan's 10 m/s
    // speed change is capped there).
    t.max_speed = 5.0;
    let ctx = ItemContext {
        world: m.world.clone(),
        origin: m.origin,
        home,
        inflation: m.robot_radius + t.plan_margin,
        default_speed: t.max_speed,
    };
    // As QGC leaves them, two items have no altitude: refused, naming the first.
    let e = to_steps(&plan.items, &ctx).unwrap_err();
    assert_eq!(e.seq(), 5, "{e}");
    assert!(e.to_string().contains("no altitude"), "{e}");
    plan.resolve_terrain(m.origin.alt + ground);
    let steps = to_steps(&plan.items, &ctx).unwrap();
    let roi_seq = 4u16;
    let NavItem::Roi { at: Some(roi) } = steps[roi_seq as usize].item else {
        panic!("item 4 is the ROI: {:?}", steps[4])
    };
    let NavItem::Loiter {
        pos: Some(loiter),
        time_s: Some(loiter_s),
        ..
    } = steps[6].item
    else {
        panic!("item 6 is the loiter: {:?}", steps[6])
    };
    assert_eq!(loiter_s, 30.0);

    let mut sc = SitlConfig::new(params.clone(), VehicleState::at_rest(home));
    sc.ground_height = Some(ground);
    let mut v = InProcessVehicle::from_config(&sc).unwrap();
    let mut c = Commander::new(&m, params, t, home, ground, Vec::new());
    let log = fly_steps(&mut c, &mut v, steps.clone(), 20_000.0);
    let n = steps.len() as u16;
    assert_eq!(all_reached(&log), (0..n).collect::<Vec<_>>());
    assert!(!c.is_armed(), "landed and disarmed");
    let radius = c.tuning().acceptance_radius;
    // Every position item reached there (the state the commander decided on is the tick's).
    for s in &steps {
        let at = log.iter().find(|k| k.reached.contains(&s.seq)).unwrap();
        let p = at.state.position;
        let want = match s.item {
            NavItem::Waypoint { pos, .. } => Some(pos),
            NavItem::Loiter { pos, .. } => pos,
            _ => None,
        };
        if let Some(w) = want {
            assert!(
                (p - w).norm() <= radius + 0.01,
                "item {} reached {:.2} m from it",
                s.seq,
                (p - w).norm()
            );
        }
    }
    // The loiter: there for its 30 s before it is reached.
    let done = reached_at(&log, 6, 0);
    let held = log
        .iter()
        .rev()
        .filter(|k| k.state.time.secs() <= done)
        .take_while(|k| (k.state.position - loiter).norm() <= radius)
        .count() as f64
        * 0.01;
    assert!(held >= 30.0, "held the loiter {held:.2} s");
    // The heading on the ROI from item 4 on, away from it; a turn (at 45°/s, ≤ 180°) may take
    // 4.5 s.
    let t_roi = reached_at(&log, roi_seq, 0);
    let (mut worst, mut off_since, mut ticks): (f64, Option<f64>, usize) = (0.0, None, 0);
    for k in log.iter().filter(|k| k.state.time.secs() >= t_roi) {
        let t = k.state.time.secs();
        let d = roi - k.state.position;
        if d.xy().norm() < 20.0 || k.state.position.z < ground + 1.0 {
            off_since = None;
            continue;
        }
        let e = qp_wire::frames::wrap_pi(yaw_of(&k.state) - d.y.atan2(d.x))
            .abs()
            .to_degrees();
        if e > 5.0 {
            let since = *off_since.get_or_insert(t);
            assert!(
                t - since <= 4.5,
                "heading {e:.1}° off the ROI for {:.1} s at t = {t:.1} s",
                t - since
            );
        } else {
            off_since = None;
            worst = worst.max(e);
        }
        ticks += 1;
    }
    assert!(ticks > 10_000, "{ticks} ticks with the ROI set");
    let clear = log
        .iter()
        .map(|k| m.world.block_clearance(&k.state.position))
        .fold(f64::INFINITY, f64::min);
    let flight_s = log.last().unwrap().state.time.secs();
    eprintln!(
        "MultiRotor plan: {flight_s:.0} s flown, loiter held {held:.1} s, ROI worst {worst:.2}° \
         over {ticks} ticks, building clearance {clear:.2} m"
    );
    assert!(clear >= m.robot_radius, "{clear:.2} m from a building");
}

// ---- geofences ---------------------------------------------------------------------------------

/// A commander and an in-process vehicle landed below the double pillar's start (0, −3), with
/// the file mission: take off, fly through the gap between the pillars to (0, 3), land.
fn setup_pillars() -> (Commander, InProcessVehicle) {
    let m = crate::mission::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/missions/double_pillar.json"
    ))
    .unwrap();
    let params = VehicleParams::preset("crazyflie").unwrap();
    let ground = m.world.bounds.min.z;
    let home = Vector3::new(m.start.x, m.start.y, ground);
    let mut sc = SitlConfig::new(params.clone(), VehicleState::at_rest(home));
    sc.ground_height = Some(ground);
    let v = InProcessVehicle::from_config(&sc).unwrap();
    let t = Tuning::for_mission(&m, Gains::tuned(), &home);
    let c = Commander::new(&m, params, t, home, ground, Commander::file_mission(&m));
    (c, v)
}

/// An exclusion hexagon across the gap between the pillars.
fn hexagon_fence() -> Fence {
    use crate::fence::{Shape, Zone, ZoneKind};
    let v = vec![
        [-1.1, 0.0],
        [-0.6, -0.6],
        [0.6, -0.6],
        [1.1, 0.0],
        [0.6, 0.6],
        [-0.6, 0.6],
    ];
    Fence {
        zones: vec![Zone::new(ZoneKind::Exclusion, Shape::Polygon(v)).unwrap()],
    }
}

/// The smallest horizontal distance from what the stages still fly to what `fence` forbids.
fn planned_clearance(c: &Commander, fence: &Fence) -> f64 {
    let Job::Stages(stages) = &c.job else {
        panic!("not flying stages")
    };
    let mut d = f64::INFINITY;
    for st in stages {
        let n = (st.traj.duration() / 0.01).ceil() as usize;
        for k in 0..=n {
            let p = st.traj.sample(k as f64 * 0.01).pos;
            d = d.min(fence.clearance([p.x, p.y]));
        }
    }
    d
}

/// Arm and start the file mission, fly until its takeoff is reached; the events.
fn start_and_climb(c: &mut Commander, v: &mut InProcessVehicle) -> Vec<Event> {
    let t0 = WallTime::ZERO;
    run(c, v, t0, 5);
    request(c, v, t0, Request::Arm { force: false }).unwrap();
    request(c, v, t0, Request::MissionStart { first: None }).unwrap();
    let mut events = Vec::new();
    for _ in 0..300 {
        events.extend(run(c, v, t0, 10));
        if reached(&events).contains(&0) {
            return events;
        }
    }
    panic!("takeoff never reached: {:?}", texts(&events));
}

#[test]
fn a_fence_uploaded_on_the_ground_is_planned_around() {
    let (mut c, mut v) = setup_pillars();
    let t0 = WallTime::ZERO;
    run(&mut c, &mut v, t0, 5);
    let fence = hexagon_fence();
    request(&mut c, &mut v, t0, Request::SetFence(fence.clone())).unwrap();
    request(&mut c, &mut v, t0, Request::Arm { force: false }).unwrap();
    request(&mut c, &mut v, t0, Request::MissionStart { first: None }).unwrap();
    // The plan keeps the trajectory's clearance (robot radius + half the margin) from it;
    // without the fence it goes straight through the gap.
    let r = c.map.mission.robot_radius;
    assert!(
        planned_clearance(&c, &fence) >= r,
        "{}",
        planned_clearance(&c, &fence)
    );
    let (mut bare, mut v2) = setup_pillars();
    run(&mut bare, &mut v2, t0, 5);
    request(&mut bare, &mut v2, t0, Request::Arm { force: false }).unwrap();
    request(
        &mut bare,
        &mut v2,
        t0,
        Request::MissionStart { first: None },
    )
    .unwrap();
    assert_eq!(planned_clearance(&bare, &fence), 0.0);
}

#[test]
fn a_fence_clear_of_the_path_changes_nothing_in_flight() {
    use crate::fence::{Shape, Zone, ZoneKind};
    let (mut c, mut v) = setup_pillars();
    let t0 = WallTime::ZERO;
    start_and_climb(&mut c, &mut v);
    run(&mut c, &mut v, t0, 50);
    let Job::Stages(before) = &c.job else {
        panic!("not flying")
    };
    let before: Vec<f64> = before.iter().map(|s| s.traj.duration()).collect();
    let corner = Fence {
        zones: vec![Zone::new(
            ZoneKind::Exclusion,
            Shape::Circle {
                center: [3.0, 4.5],
                radius: 0.3,
            },
        )
        .unwrap()],
    };
    request(&mut c, &mut v, t0, Request::SetFence(corner)).unwrap();
    let said = texts(&c.take_events());
    assert!(said.iter().any(|t| t.contains("flying on")), "{said:?}");
    assert!(!c.is_planning() && c.mode() == FlightMode::Mission);
    let Job::Stages(after) = &c.job else {
        panic!("not flying")
    };
    let after: Vec<f64> = after.iter().map(|s| s.traj.duration()).collect();
    assert_eq!(before, after, "the same stages fly on");
}

#[test]
fn a_fence_across_the_path_in_flight_is_flown_around_to_the_goal() {
    let (mut c, mut v) = setup_pillars();
    let t0 = WallTime::ZERO;
    let mut events = start_and_climb(&mut c, &mut v);
    let y = c.last_state.unwrap().position.y;
    assert!(y < -2.5, "still before the gap: {y}");
    let fence = hexagon_fence();
    request(&mut c, &mut v, t0, Request::SetFence(fence.clone())).unwrap();
    events.extend(c.take_events());
    assert!(
        texts(&events)
            .iter()
            .any(|t| t.contains("fence in the way")),
        "{:?}",
        texts(&events)
    );
    assert_eq!(
        c.mode(),
        FlightMode::Mission,
        "replanned: {:?}",
        texts(&events)
    );
    let r = c.map.mission.robot_radius;
    let mut min_d = f64::INFINITY;
    for _ in 0..600 {
        events.extend(run(&mut c, &mut v, t0, 10));
        let p = c.last_state.unwrap().position;
        min_d = min_d.min(fence.clearance([p.x, p.y]));
        if !c.is_armed() {
            break;
        }
    }
    assert!(min_d >= r, "came within {min_d:.3} m of the fence");
    assert_eq!(reached(&events), vec![0, 1, 2], "{:?}", texts(&events));
    assert!(!c.is_armed());
    let p = c.last_state.unwrap().position;
    assert!(
        (p.xy() - nalgebra::Vector2::new(0.0, 3.0)).norm() < 0.1,
        "{p}"
    );
}

#[test]
fn a_fence_that_leaves_no_path_in_flight_says_so_and_holds() {
    use crate::fence::{Shape, Zone, ZoneKind};
    let (mut c, mut v) = setup_pillars();
    let t0 = WallTime::ZERO;
    start_and_climb(&mut c, &mut v);
    // An inclusion circle around the vehicle only: the goal is outside it.
    let p = c.last_state.unwrap().position;
    let fence = Fence {
        zones: vec![Zone::new(
            ZoneKind::Inclusion,
            Shape::Circle {
                center: [p.x, p.y],
                radius: 1.5,
            },
        )
        .unwrap()],
    };
    // The fence is taken; the mission's new plan it starts is what fails.
    request(&mut c, &mut v, t0, Request::SetFence(fence)).unwrap();
    let said = texts(&c.take_events());
    assert!(
        said.iter().any(|t| t.starts_with("no path with the fence")),
        "{said:?}"
    );
    assert_eq!(c.mode(), FlightMode::Loiter);
    run(&mut c, &mut v, t0, 300);
    let q = c.last_state.unwrap().position;
    assert!(c.is_armed());
    assert!((q - p).norm() < 0.3, "held near {p}, now {q}");
}

#[test]
fn a_fence_that_arrives_while_the_mission_is_planned_is_planned_with() {
    let (mut c, mut v) = setup_pillars();
    let t0 = WallTime::ZERO;
    run(&mut c, &mut v, t0, 5);
    request(&mut c, &mut v, t0, Request::Arm { force: false }).unwrap();
    // The mission's plan is out (not run yet) when the fence comes.
    c.handle(Request::MissionStart { first: None }, t0).unwrap();
    let id = c.take_started_plan().unwrap();
    let old = c.take_plan_jobs();
    assert_eq!(old.len(), 1);
    let fence = hexagon_fence();
    c.handle(Request::SetFence(fence.clone()), t0).unwrap();
    let new = c.take_plan_jobs();
    assert_eq!(new.len(), 1, "planned again with the fence");
    assert_eq!(new[0].id(), id, "for the same request");
    // The old plan comes back first: dropped; the new one is flown and answers the request.
    for job in old.into_iter().chain(new) {
        c.plan_finished(job.run());
    }
    assert_eq!(c.take_answers(), vec![(id, Ok(()))]);
    assert!(planned_clearance(&c, &fence) >= c.map.mission.robot_radius);
}

/// RTL's destination (PX4's multicopter RTL_TYPE 0): the nearest of home and the rally points,
/// horizontally; home on a tie and with no rally points; an upload replaces them and a clear
/// empties them.
#[test]
fn rtl_goes_to_the_nearest_of_home_and_the_rally_points() {
    let (mut c, _) = setup();
    let home = c.home();
    let near = home + Vector3::new(3.0, 0.0, 1.0);
    let far = home + Vector3::new(8.0, 4.0, 0.5);
    let at = |c: &Commander, p: Vector3<f64>| c.nav().rtl_destination(&p);
    assert_eq!(at(&c, far), (home, None), "no rally points: home");
    c.handle(Request::SetRally(vec![far, near]), WallTime::ZERO)
        .unwrap();
    assert_eq!(at(&c, near + Vector3::new(0.2, 0.1, 0.0)), (near, Some(1)));
    assert_eq!(at(&c, far - Vector3::new(0.5, 0.0, 2.0)), (far, Some(0)));
    // Height does not count; home wins a tie.
    assert_eq!(at(&c, home + Vector3::new(0.0, 0.0, 5.0)), (home, None));
    assert_eq!(at(&c, home + Vector3::new(1.5, 0.0, 0.0)), (home, None));
    assert!(matches!(
        c.rtl_purpose(),
        planning::Purpose::Rtl { to, rally: None } if to == home
    ));
    c.handle(Request::SetRally(Vec::new()), WallTime::ZERO)
        .unwrap();
    assert_eq!(at(&c, near), (home, None), "cleared: home again");
}
