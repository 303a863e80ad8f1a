//! Fetch-like manipulation tasks on rapier3d: a 7-DoF arm with a two-finger
//! parallel gripper over a table, driven like MuJoCo Fetch's mocap control.
//!
//! The arm's links are kinematic bodies moved by forward kinematics of the
//! joint angles that IK solves for each new gripper target (so they never
//! leave their limits, and the gripper is clamped above the table). For
//! PickAndPlace the fingers are dynamic bodies on motorised prismatic
//! joints, so grasps hold by friction against a squeezing force, as real
//! fingers do; the other tasks block the gripper closed, as Fetch does, and
//! their pads are part of the hand.

pub mod fidelity;
pub mod fingers;
pub mod kinematics;
pub mod scripted;

use crate::{EnvKind, EnvSpec, GoalEnv, Obs, StepInfo};
use fingers::FingerModel;
use kinematics::{Q, fk, ik};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng, rngs::SmallRng};
use rapier3d::glamx::glam::{EulerRot, Quat};
use rapier3d::prelude::*;

/// Table top height, as Fetch's (its table0 is 0.2 high, centred at z = 0.2).
pub const TABLE_TOP: f32 = 0.4;
/// The cube's half edge, as Fetch's object0 box.
pub const CUBE_HALF: f32 = 0.025;
/// The Slide puck, as FetchSlide's cylinder: radius and half height.
pub const PUCK_RADIUS: f32 = 0.025;
pub const PUCK_HALF_HEIGHT: f32 = 0.02;
/// Finger pads: half extents (along tool x, opening y, height z).
pub const PAD_HALF: [f32; 3] = [0.012, 0.006, 0.022];
/// Most each finger opens (inner face from the centre plane), Fetch's finger joint range.
pub const MAX_OPEN: f32 = 0.05;
pub const CONTROL_DT: f32 = 0.04;
/// How far the gripper moves in a step per unit of action. Fetch asks its
/// mocap for 5 cm, but the weld lags: under a held full action its gripper
/// moves 3.3 cm a step along x, y and z (a little less in its first step,
/// from rest), and half that at half the action
/// (`bench/peer/fetch_resets.py`, `action_probe`). Our hand reaches its
/// target within the step, so its target is the step Fetch's gripper
/// makes, not the one Fetch asks for.
pub const GRIP_STEP: f32 = 0.033;
const SUBSTEPS: usize = 7;
/// The time limit and the goal's radius are the spec's.
pub use spec::arm::{DISTANCE_THRESHOLD, MAX_STEPS};
/// How much a Slide strike gives back: the pad–puck pair's restitution at
/// approach speed `v` (m/s), `STRIKE_BOUNCE.0 · v^STRIKE_BOUNCE.1`, at most
/// `STRIKE_BOUNCE_MAX`. Fetch's puck leaves a strike at 1.32 times the
/// gripper's speed at full action, 1.41 at half and 1.58 at a quarter, on
/// average over where in its stride the gripper meets it (MuJoCo's soft
/// contact gives more back the slower it is hit); one coefficient here gave
/// 1.26, 1.12 and 1.0. This curve gives 1.32, 1.37 and 1.47 (`sim
/// fidelity`'s `slide_strike_gaps`, beside `bench/peer/fetch_resets.py
/// --strike`).
pub const STRIKE_BOUNCE: (f32, f32) = (0.36, -0.75);
/// Below 1: rapier bounces a contact of restitution 1 or more even at rest.
/// Binds below 0.26 m/s, so a quarter-action strike gets it.
pub const STRIKE_BOUNCE_MAX: f32 = 0.95;
/// Slide's and PickAndPlace's contacts are made within 2 mm instead of
/// rapier's default 2 cm. With the default, a Slide strike slower than
/// about 0.3 m/s gave no bounce at any restitution (0.9 still sent the puck
/// off at the gripper's speed), and a pad coming down 2 – 5 mm beside the
/// cube caught on its edge and stopped the hand, so that grasps 2 cm off
/// the fingers' centre plane failed where Fetch's succeed (`sim
/// fidelity`'s `grasp_basin`).
pub const PREDICTION_DISTANCE: f32 = 0.002;

/// The restitution of a strike at approach speed `v` (m/s).
pub fn strike_restitution(v: f32) -> f32 {
    (STRIKE_BOUNCE.0 * v.max(1e-3).powf(STRIKE_BOUNCE.1)).min(STRIKE_BOUNCE_MAX)
}

/// Sets the Slide pads' restitution with the puck from each contact's
/// approach speed (`strike_restitution`). Only the pads ask for it, and
/// only their pairs with a moving body (the puck) bounce: with the table
/// and the floor they are dead.
struct StrikeBounce;

impl PhysicsHooks for StrikeBounce {
    fn modify_solver_contacts(&self, ctx: &mut ContactModificationContext) {
        let (Some(b1), Some(b2)) = (ctx.rigid_body1, ctx.rigid_body2) else {
            return;
        };
        let (r1, r2) = (&ctx.bodies[b1], &ctx.bodies[b2]);
        if !(r1.is_dynamic() && r2.is_dynamic()) {
            return;
        }
        let dv = r1.linvel() - r2.linvel();
        if let Some(m) = ctx.rigid_mut() {
            *m.restitution = strike_restitution(dv.dot(*m.normal).abs());
        }
    }
}
/// The free fingers' motors: N/m, N·s/m, and the most force (N), their squeeze.
const FINGER_STIFFNESS: f32 = 4000.0;
const FINGER_DAMPING: f32 = 120.0;
const FINGER_MAX_FORCE: f32 = 20.0;
/// The hand's pull towards its target: N/m, N·s/m, and the most force (N).
const HAND_STIFFNESS: f32 = 6000.0;
const HAND_DAMPING: f32 = 150.0;
const HAND_MAX_FORCE: f32 = 40.0;
/// Where the grip point starts in the table plane. Fetch's arm is larger
/// than this one, so its start (1.342, 0.749) is moved into this arm's
/// reach; every other position (table, objects, goals) is placed relative
/// to it exactly as Fetch places them relative to its initial gripper.
pub const GRIP_START_XY: [f32; 2] = [0.55, 0.0];
/// The grip point may not go lower: the pads then just clear the table.
pub const GRIP_MIN_Z: f32 = TABLE_TOP + PAD_HALF[2] + 0.004;
/// Objects must start at least this far (in the table plane) from the
/// gripper, as in every Fetch object task.
pub const MIN_OBJECT_GRIP_DISTANCE: f32 = 0.1;
/// Fetch's floor: what falls off the table lands here.
const FLOOR: f32 = 0.0;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Task {
    Reach,
    Push,
    Slide,
    PickAndPlace,
}

/// What a task moves: Fetch's object0, a box for Push and PickAndPlace, a
/// cylinder (the puck) for Slide.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Object {
    Cube,
    Puck,
}

impl Object {
    /// The centre's height above the table when it rests there.
    pub fn rest_height(self) -> f32 {
        match self {
            Object::Cube => CUBE_HALF,
            Object::Puck => PUCK_HALF_HEIGHT,
        }
    }
}

/// Everything that sets one arm task apart from the others, as data; the
/// rest of the scene and the control are the same for all four.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskParams {
    /// The `env.kind` that names the task.
    pub kind: EnvKind,
    /// What the task moves; Reach moves nothing, its goal is the gripper's.
    pub object: Option<Object>,
    /// The fingers move (PickAndPlace only); the other tasks block them
    /// closed, as Fetch does.
    pub gripper_free: bool,
    /// The grip point's height at reset. Fetch lifts its gripper by
    /// `gripper_extra_height` (0.2 for Reach and PickAndPlace: 0.1347 above
    /// the table; 0 for Push and −0.02 for Slide: fingers down on the
    /// table, where these pads just clear it).
    pub grip_start_z: f32,
    /// The table's centre (x, y) from the grip point's start, and its half
    /// extents, placed as Fetch's table0 is from its initial gripper (0.5 x
    /// 0.7 m; Slide's 1.25 x 0.9 m, reaching 0.96 m ahead of the gripper).
    pub table_from_grip: [f32; 2],
    pub table_half: [f32; 2],
    /// Friction of the table top, and of the puck. Slide's is Fetch's 0.1.
    /// Fetch's is 1 elsewhere; here 0.5, so the cube (friction 1) meets the
    /// table with 0.75 (rapier averages the two). At 1 a cube pushed by
    /// these pads, which reach up to its middle where Fetch's fingertips
    /// push it lower, sticks more often (scripted Push 0.94 against 0.97;
    /// docs/FETCH.md).
    pub friction: f32,
    /// Fetch's `obj_range`, `target_range` and `target_offset` (x).
    pub obj_range: f32,
    pub target_range: f32,
    pub target_offset: f32,
    /// Half of the goals are lifted, up to 0.45 m (PickAndPlace's).
    pub goals_in_the_air: bool,
    /// The pads give the puck back some of a strike (`StrikeBounce`).
    pub strike_bounce: bool,
    /// Contacts are made within `PREDICTION_DISTANCE`.
    pub close_contacts: bool,
}

const REACH: TaskParams = TaskParams {
    kind: EnvKind::Reach,
    object: None,
    gripper_free: false,
    grip_start_z: TABLE_TOP + 0.1347,
    table_from_grip: [-0.0418, 0.0009],
    table_half: [0.25, 0.35],
    friction: 0.5,
    obj_range: 0.15,
    target_range: 0.15,
    target_offset: 0.0,
    goals_in_the_air: false,
    strike_bounce: false,
    close_contacts: false,
};

// The other tasks as they differ from Reach.
const PUSH: TaskParams = TaskParams {
    kind: EnvKind::Push,
    object: Some(Object::Cube),
    grip_start_z: GRIP_MIN_Z,
    table_from_grip: [-0.0455, 0.0009],
    ..REACH
};

const SLIDE: TaskParams = TaskParams {
    kind: EnvKind::Slide,
    object: Some(Object::Puck),
    grip_start_z: GRIP_MIN_Z,
    table_from_grip: [0.3317, 0.0011],
    table_half: [0.625, 0.45],
    friction: 0.1,
    obj_range: 0.1,
    target_range: 0.3,
    target_offset: 0.4,
    strike_bounce: true,
    close_contacts: true,
    ..REACH
};

const PICK_AND_PLACE: TaskParams = TaskParams {
    kind: EnvKind::PickAndPlace,
    object: Some(Object::Cube),
    gripper_free: true,
    goals_in_the_air: true,
    close_contacts: true,
    ..REACH
};

impl Task {
    pub const ALL: [Task; 4] = [Task::Reach, Task::Push, Task::Slide, Task::PickAndPlace];

    /// The task's figures.
    pub fn params(self) -> &'static TaskParams {
        match self {
            Task::Reach => &REACH,
            Task::Push => &PUSH,
            Task::Slide => &SLIDE,
            Task::PickAndPlace => &PICK_AND_PLACE,
        }
    }
    pub fn parse(name: &str) -> Option<Task> {
        Task::of(EnvKind::parse(name)?)
    }
    /// The arm task of an `env.kind`: every kind but bit flipping.
    pub fn of(kind: EnvKind) -> Option<Task> {
        Task::ALL.into_iter().find(|t| t.kind() == kind)
    }
    pub fn name(self) -> &'static str {
        self.kind().name()
    }
    /// The `env.kind` that names this task.
    pub fn kind(self) -> EnvKind {
        self.params().kind
    }
    pub fn has_object(self) -> bool {
        self.params().object.is_some()
    }
    pub fn gripper_free(self) -> bool {
        self.params().gripper_free
    }
    /// Whether a reset's goal lies above where the object rests (more than
    /// 1 mm): such a goal needs the object carried, not pushed. Only
    /// PickAndPlace draws them.
    pub fn goal_in_the_air(self, obs: &Obs) -> bool {
        self.has_object() && obs.desired_goal[2] > obs.observation[5] + 0.001
    }

    /// The task's spec, known without building its world.
    pub fn spec(self) -> EnvSpec {
        self.kind().spec(0)
    }

    /// The grip point at reset.
    pub fn grip_start(self) -> [f32; 3] {
        [
            GRIP_START_XY[0],
            GRIP_START_XY[1],
            self.params().grip_start_z,
        ]
    }

    /// The table: centre (x, y) and half extents.
    pub fn table(self) -> ([f32; 2], [f32; 2]) {
        let ([x, y], p) = (GRIP_START_XY, self.params());
        let [dx, dy] = p.table_from_grip;
        ([x + dx, y + dy], p.table_half)
    }

    /// Fetch's `obj_range`, `target_range` and `target_offset` (x).
    pub fn ranges(self) -> (f32, f32, f32) {
        let p = self.params();
        (p.obj_range, p.target_range, p.target_offset)
    }
}

/// Where a reset puts the object.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Place {
    /// Resting on the table at (x, y).
    Table([f32; 2]),
    /// Between the fingers at the start pose (PickAndPlace's grasped start).
    Held,
}

/// Rendering and tests read the scene through this.
#[derive(Debug, Clone, Copy)]
pub struct Snapshot {
    pub joints: [[f32; 3]; 8],
    pub fingers: [[f32; 3]; 2],
    pub object: [f32; 3],
    pub goal: [f32; 3],
}

pub struct Fetch {
    task: Task,
    world: PhysicsWorld,
    /// Kinematic target the hand is pulled towards (MuJoCo Fetch's mocap body).
    mocap: RigidBodyHandle,
    palm: RigidBodyHandle,
    links: [RigidBodyHandle; 7],
    fingers: [RigidBodyHandle; 2],
    finger_joints: [ImpulseJointHandle; 2],
    object: Option<RigidBodyHandle>,
    q: Q,
    grip: Vector3<f32>,
    goal: [f32; 3],
    obs: Obs,
    t: usize,
    prev_grip: Vector3<f32>,
    /// Share of resets that start with the cube held (training aid, 0 by default).
    grasped_start: f64,
    /// Where Fetch's fingers would be; the free fingers' motors follow it.
    finger_model: FingerModel,
}

/// Link `i` as a capsule: from joint i towards joint i+1, radius. The last
/// link (flange) stops at the palm's top, clear of the fingers.
fn link_segment(f: &kinematics::Frames, i: usize) -> (Vec3, Vec3, f32) {
    let a = v3(&f.points[i]);
    let b = v3(&f.points[i + 1]);
    if i == 6 {
        (a, a + (b - a) * 0.45, 0.025)
    } else {
        (a, b, 0.04)
    }
}

/// Links below this index have no collider (they stay far above the table).
const FIRST_COLLIDING_LINK: usize = 4;

/// A link body's pose: at joint `a`, its local z along the link towards `b`.
fn link_pose(a: Vec3, b: Vec3) -> Pose {
    Pose::from_parts(a, Quat::from_rotation_arc(Vec3::Z, (b - a).normalize()))
}

fn v3(v: &Vector3<f64>) -> Vec3 {
    Vec3::new(v.x as f32, v.y as f32, v.z as f32)
}

fn quat(q: &UnitQuaternion<f64>) -> Quat {
    Quat::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize()
}

/// Collision groups: the arm's links only meet the object.
const G_TABLE: Group = Group::GROUP_1;
const G_ARM: Group = Group::GROUP_2;
const G_HAND: Group = Group::GROUP_3;
const G_OBJECT: Group = Group::GROUP_4;

fn groups(member: Group, filter: Group) -> InteractionGroups {
    InteractionGroups::new(member, filter, InteractionTestMode::And)
}

/// A world with the figures every task shares, and its task's contacts.
fn world(p: &TaskParams) -> PhysicsWorld {
    let mut w = PhysicsWorld::new();
    w.gravity = Vec3::new(0.0, 0.0, -9.81);
    w.integration_parameters.dt = CONTROL_DT / SUBSTEPS as f32;
    w.integration_parameters.num_solver_iterations = 4;
    // No CCD: nothing here moves more than a pad's thickness in one
    // substep (the physics tests pass with the same figures without it),
    // and rapier's CCD pass allocates three buffers every substep.
    w.integration_parameters.max_ccd_substeps = 0;
    w.integration_parameters.friction_model = FrictionModel::Coulomb;
    w.integration_parameters.normalized_allowed_linear_error = 0.001;
    // Stiffer contacts with the (fixed) table: a tipped cube pressed by
    // the hand must not sink into it.
    w.integration_parameters
        .static_contact_softness
        .natural_frequency = 200.0;
    if p.gripper_free {
        // As stiff between bodies: at rapier's default (30 Hz, scaled
        // by the bodies' masses) fingers squeezing at their 20 N sank
        // through a held cube, where Fetch's stop on its faces.
        w.integration_parameters.contact_softness.natural_frequency = 200.0;
    }
    if p.close_contacts {
        w.integration_parameters.normalized_prediction_distance = PREDICTION_DISTANCE;
    }
    w
}

/// The task's table, and the floor below it.
fn add_table(w: &mut PhysicsWorld, task: Task) {
    let (centre, half) = task.table();
    let table =
        RigidBodyBuilder::fixed().translation(Vec3::new(centre[0], centre[1], TABLE_TOP - 0.2));
    let table_col = ColliderBuilder::cuboid(half[0], half[1], 0.2)
        .friction(task.params().friction)
        .collision_groups(groups(G_TABLE, G_HAND | G_OBJECT));
    w.insert(table, table_col);
    let floor = RigidBodyBuilder::fixed().translation(Vec3::new(0.0, 0.0, FLOOR - 0.5));
    let floor_col = ColliderBuilder::cuboid(10.0, 10.0, 0.5)
        .friction(1.0)
        .collision_groups(groups(G_TABLE, G_OBJECT));
    w.insert(floor, floor_col);
}

/// The object, resting on the table or held square to the pads at the
/// start pose (`grip`, `tool`), as a grasp leaves it.
fn add_object(
    w: &mut PhysicsWorld,
    p: &TaskParams,
    shape: Object,
    place: Place,
    grip: Vec3,
    tool: Quat,
) -> RigidBodyHandle {
    let col = match shape {
        Object::Puck => ColliderBuilder::cylinder(PUCK_HALF_HEIGHT, PUCK_RADIUS)
            .rotation(Vec3::new(std::f32::consts::FRAC_PI_2, 0.0, 0.0))
            .friction(p.friction),
        Object::Cube => ColliderBuilder::cuboid(CUBE_HALF, CUBE_HALF, CUBE_HALF).friction(1.0),
    };
    let col = col
        .density(600.0)
        .restitution(0.0)
        .collision_groups(groups(G_OBJECT, G_TABLE | G_ARM | G_HAND));
    let pose = match place {
        Place::Table([x, y]) => {
            Pose::from_translation(Vec3::new(x, y, TABLE_TOP + shape.rest_height()))
        }
        Place::Held => Pose::from_parts(grip, tool),
    };
    let body = RigidBodyBuilder::dynamic().pose(pose).can_sleep(false);
    w.insert(body, col).0
}

impl Fetch {
    pub fn new(task: Task) -> Self {
        let mut env = Fetch {
            task,
            world: PhysicsWorld::new(),
            mocap: RigidBodyHandle::invalid(),
            palm: RigidBodyHandle::invalid(),
            links: [RigidBodyHandle::invalid(); 7],
            fingers: [RigidBodyHandle::invalid(); 2],
            finger_joints: [ImpulseJointHandle::invalid(); 2],
            object: None,
            q: Q::from(kinematics::REST),
            grip: Vector3::from(task.grip_start()),
            finger_model: FingerModel::default(),
            goal: [0.0; 3],
            obs: Obs::default(),
            t: 0,
            prev_grip: Vector3::from(task.grip_start()),
            grasped_start: 0.0,
        };
        env.reset(0);
        env
    }

    /// PickAndPlace whose resets start, with probability `share`, with
    /// the cube squeezed between the fingers at the start pose (the goal
    /// drawn as always). The HER paper starts half of its pick-and-place
    /// training episodes from such a state to make lifting reachable by
    /// exploration; test episodes never start so.
    pub fn with_grasped_start(share: f64) -> Self {
        assert!(
            (0.0..=1.0).contains(&share),
            "a grasped start's share must be in [0, 1]"
        );
        let mut env = Fetch::new(Task::PickAndPlace);
        env.grasped_start = share;
        env
    }

    /// Builds the scene afresh: resets are exact because nothing survives
    /// them. `Held` puts the cube between the fingers, which squeeze it.
    /// The parts are inserted in this order, always: rapier's handles, and
    /// with them the simulation, follow the order of insertion.
    fn build(&mut self, object: Option<Place>) {
        let p = self.task.params();
        let mut w = world(p);
        add_table(&mut w, self.task);
        let (grip, tool) = self.add_arm(&mut w);
        let held = object == Some(Place::Held);
        self.add_hand(&mut w, grip, tool);
        self.add_fingers(&mut w, grip, tool, held);
        self.object = object
            .zip(p.object)
            .map(|(place, shape)| add_object(&mut w, p, shape, place, grip, tool));
        self.world = w;
        self.grip = Vector3::new(grip.x, grip.y, grip.z);
        if held {
            // One control period at the start pose: the squeeze takes hold
            // before the first observation.
            let ctrl = self.finger_model.command(self.finger_openings(), -1.0);
            self.advance(self.grip, ctrl);
        }
        self.prev_grip = self.grip;
    }

    /// The arm at the start pose: IK for the task's start, the links placed
    /// by FK. Returns the grip point and the tool's rotation there.
    fn add_arm(&mut self, w: &mut PhysicsWorld) -> (Vec3, Quat) {
        self.q = Q::from(kinematics::REST);
        let [sx, sy, sz] = self.task.grip_start();
        let start = Vector3::new(sx as f64, sy as f64, sz as f64);
        ik(&mut self.q, &start, 100);
        let f = fk(&self.q);
        // Only the forearm, wrist and flange come near the object: the rest
        // of the arm is drawn from kinematics and needs no collider.
        for i in FIRST_COLLIDING_LINK..7 {
            let (a, b, r) = link_segment(&f, i);
            let half = (b - a).length() * 0.5;
            let body = RigidBodyBuilder::kinematic_velocity_based().pose(link_pose(a, b));
            let col = ColliderBuilder::capsule_z(half, r)
                .translation(Vec3::new(0.0, 0.0, half))
                .collision_groups(groups(G_ARM, G_OBJECT));
            self.links[i] = w.insert(body, col).0;
        }
        (v3(&f.points[7]), quat(&f.tool))
    }

    /// The hand is a dynamic body pulled to the kinematic mocap target by
    /// force-limited linear motors (orientation locked): it follows the
    /// arm closely, yet pushes on what it meets with bounded force, as a
    /// real arm (and Fetch's soft mocap weld) does.
    fn add_hand(&mut self, w: &mut PhysicsWorld, grip: Vec3, tool: Quat) {
        let start_pose = Pose::from_parts(grip, tool);
        self.mocap = w.insert_body(RigidBodyBuilder::kinematic_velocity_based().pose(start_pose));
        let palm_body = RigidBodyBuilder::dynamic()
            .pose(start_pose)
            .gravity_scale(0.0)
            .can_sleep(false);
        // Palm box above the pads (tool z points down, so "above" is -z).
        let palm_col = ColliderBuilder::cuboid(0.02, MAX_OPEN + 2.0 * PAD_HALF[1], 0.012)
            .translation(Vec3::new(0.0, 0.0, -(PAD_HALF[2] + 0.014)))
            .density(4000.0)
            .collision_groups(groups(G_HAND, G_OBJECT | G_TABLE));
        self.palm = w.insert(palm_body, palm_col).0;
        let mut weld = GenericJointBuilder::new(JointAxesMask::ANG_AXES).contacts_enabled(false);
        for axis in [JointAxis::LinX, JointAxis::LinY, JointAxis::LinZ] {
            weld = weld
                .motor_model(axis, MotorModel::ForceBased)
                .motor_position(axis, 0.0, HAND_STIFFNESS, HAND_DAMPING)
                .motor_max_force(axis, HAND_MAX_FORCE);
        }
        w.insert_impulse_joint(self.mocap, self.palm, weld);
    }

    /// The finger pads. They start closed, as Fetch's finger joints start
    /// at 0; on a held cube's faces, squeezing, when it starts in the
    /// gripper.
    fn add_fingers(&mut self, w: &mut PhysicsWorld, grip: Vec3, tool: Quat, held: bool) {
        let p = self.task.params();
        let open = if held { CUBE_HALF } else { 0.0 };
        self.finger_model = FingerModel::at([open; 2]);
        for (k, side) in [1.0f32, -1.0].into_iter().enumerate() {
            let axis = Vec3::new(0.0, side, 0.0);
            let col = ColliderBuilder::cuboid(PAD_HALF[0], PAD_HALF[1], PAD_HALF[2])
                .translation(axis * PAD_HALF[1])
                .friction(1.5)
                .active_hooks(if p.strike_bounce {
                    ActiveHooks::MODIFY_SOLVER_CONTACTS
                } else {
                    ActiveHooks::empty()
                })
                // Free fingers as heavy as the cube and more: a light pad
                // jitters on a squeezed cube, which then creeps out.
                .density(if p.gripper_free { 8000.0 } else { 800.0 })
                .collision_groups(groups(G_HAND, G_OBJECT | G_TABLE));
            if !p.gripper_free {
                // Blocked closed, as Fetch blocks them for these tasks: the
                // pads are part of the hand, and no finger joints need solving.
                w.insert_collider(col, Some(self.palm));
                self.finger_joints[k] = ImpulseJointHandle::invalid();
                self.fingers[k] = self.palm;
                continue;
            }
            let pose = Pose::from_parts(grip + tool * (axis * open), tool);
            let body = RigidBodyBuilder::dynamic()
                .pose(pose)
                .can_sleep(false)
                .gravity_scale(0.0);
            let h = w.insert(body, col).0;
            let joint = PrismaticJointBuilder::new(axis)
                .local_anchor1(Vec3::ZERO)
                .local_anchor2(Vec3::ZERO)
                .limits([0.0, MAX_OPEN])
                .motor_position(0.0, FINGER_STIFFNESS, FINGER_DAMPING)
                .motor_model(MotorModel::ForceBased)
                .motor_max_force(FINGER_MAX_FORCE)
                .contacts_enabled(false);
            self.finger_joints[k] = w.insert_impulse_joint(self.palm, h, joint);
            self.fingers[k] = h;
        }
    }

    fn object_pos(&self) -> [f32; 3] {
        match self.object {
            Some(h) => self.world.bodies[h].translation().to_array(),
            None => self.grip.into(),
        }
    }

    /// Inner-face displacement of each finger from the centre plane.
    pub fn finger_openings(&self) -> [f32; 2] {
        let palm = self.world.bodies[self.palm].position();
        let inv = palm.inverse();
        let mut out = [0.0; 2];
        for (k, side) in [1.0f32, -1.0].into_iter().enumerate() {
            let p = inv.transform_point(self.world.bodies[self.fingers[k]].translation());
            out[k] = p.y * side;
        }
        out
    }

    fn finger_speeds(&self) -> [f32; 2] {
        let palm = &self.world.bodies[self.palm];
        let rot = palm.rotation().inverse();
        let mut out = [0.0; 2];
        for (k, side) in [1.0f32, -1.0].into_iter().enumerate() {
            let v = rot * (self.world.bodies[self.fingers[k]].linvel() - palm.linvel());
            out[k] = v.y * side;
        }
        out
    }

    fn write_obs(&mut self) {
        let grip = self.grip;
        let grip_vel = (grip - self.prev_grip) / CONTROL_DT;
        let fo = self.finger_openings();
        let fv = self.finger_speeds();
        let o = &mut self.obs.observation;
        o.clear();
        o.extend_from_slice(grip.as_slice());
        if let Some(h) = self.object {
            let b = &self.world.bodies[h];
            let p = b.translation();
            let (rx, ry, rz) = b.rotation().to_euler(EulerRot::XYZ);
            let v = b.linvel() * CONTROL_DT;
            let w = b.angvel() * CONTROL_DT;
            let gv = grip_vel * CONTROL_DT;
            o.extend_from_slice(&p.to_array());
            o.extend_from_slice(&[p.x - grip.x, p.y - grip.y, p.z - grip.z]);
            o.extend_from_slice(&fo);
            o.extend_from_slice(&[rx, ry, rz]);
            o.extend_from_slice(&[v.x - gv.x, v.y - gv.y, v.z - gv.z]);
            o.extend_from_slice(&w.to_array());
            o.extend_from_slice(gv.as_slice());
        } else {
            o.extend_from_slice(&fo);
            o.extend_from_slice((grip_vel * CONTROL_DT).as_slice());
        }
        o.extend_from_slice(&[fv[0] * CONTROL_DT, fv[1] * CONTROL_DT]);
        let ag = self.object_pos();
        self.obs.achieved_goal.clear();
        self.obs.achieved_goal.extend_from_slice(&ag);
        self.obs.desired_goal.clear();
        self.obs.desired_goal.extend_from_slice(&self.goal);
    }

    pub fn snapshot(&self) -> Snapshot {
        let f = fk(&self.q);
        let mut joints = [[0.0; 3]; 8];
        for (i, p) in f.points.iter().enumerate() {
            joints[i] = [p.x as f32, p.y as f32, p.z as f32];
        }
        Snapshot {
            joints,
            fingers: [
                self.world.bodies[self.fingers[0]].translation().to_array(),
                self.world.bodies[self.fingers[1]].translation().to_array(),
            ],
            object: self.object_pos(),
            goal: self.goal,
        }
    }

    /// Joint angles now (always within limits).
    pub fn joints(&self) -> [f64; 7] {
        self.q.into()
    }

    /// Lowest point of any arm link or pad above the table top (negative: below it).
    pub fn arm_clearance(&self) -> f32 {
        let f = fk(&self.q);
        let mut lowest = f32::MAX;
        for i in 0..7 {
            let (a, b, r) = link_segment(&f, i);
            lowest = lowest.min(a.z - r).min(b.z - r);
        }
        for k in 0..2 {
            lowest = lowest.min(self.world.bodies[self.fingers[k]].translation().z - PAD_HALF[2]);
        }
        lowest - TABLE_TOP
    }

    /// Object bottom height over the table (its lowest vertex), for the tunnelling test.
    pub fn object_bottom(&self) -> Option<f32> {
        let h = self.object?;
        let b = &self.world.bodies[h];
        let p = b.translation();
        let r = b.rotation();
        let lowest = if self.task.params().object == Some(Object::Puck) {
            // Disc rim: centre z minus the extent of the half height along the axis and the radius across it.
            let axis = *r * Vec3::Z;
            p.z - PUCK_HALF_HEIGHT * axis.z.abs()
                - PUCK_RADIUS * (1.0 - axis.z * axis.z).max(0.0).sqrt()
        } else {
            let mut m = f32::MAX;
            for sx in [-1.0f32, 1.0] {
                for sy in [-1.0f32, 1.0] {
                    for sz in [-1.0f32, 1.0] {
                        m = m.min((p + *r * (Vec3::new(sx, sy, sz) * CUBE_HALF)).z);
                    }
                }
            }
            m
        };
        Some(lowest - TABLE_TOP)
    }

    /// True when the object's centre lies inside a finger pad (passed through it).
    pub fn object_inside_finger(&self) -> bool {
        let Some(h) = self.object else { return false };
        let p = self.world.bodies[h].translation();
        (0..2).any(|k| {
            let f = self.world.bodies[self.fingers[k]].position();
            let local = f.inverse().transform_point(p);
            let c = Vec3::new(0.0, if k == 0 { PAD_HALF[1] } else { -PAD_HALF[1] }, 0.0);
            let d = (local - c).abs();
            d.x < PAD_HALF[0] && d.y < PAD_HALF[1] && d.z < PAD_HALF[2]
        })
    }

    /// The object's position and velocity (for the side-by-side figures).
    pub fn object_motion(&self) -> ([f32; 3], [f32; 3]) {
        match self.object {
            Some(h) => {
                let b = &self.world.bodies[h];
                (b.translation().to_array(), b.linvel().to_array())
            }
            None => (self.grip.into(), [0.0; 3]),
        }
    }

    /// Puts the object at `pos`, upright, moving at `vel` (the puck-coast figure).
    pub fn set_object_motion(&mut self, pos: [f32; 3], vel: [f32; 3]) {
        if let Some(h) = self.object {
            let b = &mut self.world.bodies[h];
            b.set_position(Pose::from_translation(Vec3::from_array(pos)), true);
            b.set_linvel(Vec3::from_array(vel), true);
            b.set_angvel(Vec3::ZERO, true);
        }
        self.write_obs();
    }

    pub fn grip(&self) -> [f32; 3] {
        self.grip.into()
    }

    /// Fetch's `_reset_sim` and `_sample_goal`: the object within
    /// `obj_range` of the initial gripper but at least 0.1 m from it in the
    /// table plane, the goal within `target_range` of it (plus
    /// `target_offset`); on the table for Push and Slide, in the air for
    /// half of PickAndPlace's (up to 0.45 m), anywhere in the cube around
    /// the gripper for Reach.
    fn sample(&mut self, seed: u64) {
        let mut rng = SmallRng::seed_from_u64(seed);
        let p = self.task.params();
        let [gx, gy, gz] = self.task.grip_start();
        let (obj_range, target_range, offset) = self.task.ranges();
        let mut u = |r: f32| rng.random_range(-r..r);
        let (obj, goal) = if let Some(shape) = p.object {
            let obj = loop {
                let (dx, dy) = (u(obj_range), u(obj_range));
                if (dx * dx + dy * dy).sqrt() >= MIN_OBJECT_GRIP_DISTANCE {
                    break [gx + dx, gy + dy];
                }
            };
            let rest = TABLE_TOP + shape.rest_height();
            let mut goal = [gx + offset + u(target_range), gy + u(target_range), rest];
            let mut place = Place::Table(obj);
            if p.goals_in_the_air {
                let (coin, lift) = (rng.random_bool(0.5), rng.random_range(0.0..0.45f32));
                if coin {
                    goal[2] += lift;
                }
            }
            // Drawn last, and only when asked for (PickAndPlace's training
            // envs): every other reset stays the one its seed always made.
            if self.grasped_start > 0.0 && rng.random_bool(self.grasped_start) {
                place = Place::Held;
            }
            (Some(place), goal)
        } else {
            (
                None,
                [
                    gx + u(target_range),
                    gy + u(target_range),
                    gz + u(target_range),
                ],
            )
        };
        self.build(obj);
        self.goal = goal;
    }

    /// Sets a kinematic body moving from pose `a` to pose `b` at constant
    /// velocity over one control period. Velocities set once per env step,
    /// rather than a new pose every substep, spare rapier a round of change
    /// tracking (and its allocations) per substep; the start pose is set
    /// exactly, so nothing drifts.
    fn glide(&mut self, h: RigidBodyHandle, a: Pose, b: Pose) {
        let rb = &mut self.world.bodies[h];
        let com = rb.local_center_of_mass();
        rb.set_position(a, true);
        rb.set_linvel((b * com - a * com) / CONTROL_DT, true);
        rb.set_angvel(
            (b.rotation * a.rotation.inverse()).to_scaled_axis() / CONTROL_DT,
            true,
        );
    }

    /// Gives the finger motors the model's position and speed (its speed
    /// too: damping against a still target would trail a moving one by
    /// centimetres). Only when they change, not while the model rests at a
    /// stop: a modified joint is assembled anew, with allocations.
    fn set_finger_motors(&mut self) {
        let (m, fingers) = (self.finger_model, self.finger_joints);
        let joints = &mut self.world.impulse_joints;
        let same = fingers.iter().enumerate().all(|(k, &h)| {
            joints
                .get(h)
                .and_then(|j| j.data.motor(JointAxis::LinX))
                .is_some_and(|mo| mo.target_pos == m.pos[k] && mo.target_vel == m.vel[k])
        });
        if same {
            return;
        }
        // Through the palm's joints: `get_mut` would queue island events, a
        // few allocations every substep.
        joints.map_attached_joints_mut(self.palm, |_, _, h, j| {
            if let Some(k) = fingers.iter().position(|&f| f == h) {
                j.data.set_motor(
                    JointAxis::LinX,
                    m.pos[k],
                    m.vel[k],
                    FINGER_STIFFNESS,
                    FINGER_DAMPING,
                );
            }
        });
    }

    /// Moves the kinematic arm to new joint angles over the substeps and
    /// steps physics; the free fingers' motors follow the finger model
    /// towards `finger_ctrl` (Fetch's finger targets) substep by substep.
    fn advance(&mut self, target: Vector3<f32>, finger_ctrl: [f32; 2]) {
        let from = fk(&self.q);
        let t = Vector3::new(target.x as f64, target.y as f64, target.z as f64);
        ik(&mut self.q, &t, 8);
        let to = fk(&self.q);
        for i in FIRST_COLLIDING_LINK..7 {
            let pose = |f: &kinematics::Frames| link_pose(v3(&f.points[i]), v3(&f.points[i + 1]));
            self.glide(self.links[i], pose(&from), pose(&to));
        }
        let tool = |f: &kinematics::Frames| Pose::from_parts(v3(&f.points[7]), quat(&f.tool));
        self.glide(self.mocap, tool(&from), tool(&to));
        let free = self.task.gripper_free();
        for _ in 0..SUBSTEPS {
            if free {
                self.finger_model
                    .advance(finger_ctrl, CONTROL_DT / SUBSTEPS as f32);
                self.set_finger_motors();
            }
            self.world.step_with_events(&StrikeBounce, &());
        }
        self.prev_grip = self.grip;
        let g = self.world.bodies[self.palm].translation();
        self.grip = Vector3::new(g.x, g.y, g.z);
    }
}

/// The nearest point to `t` the arm reaches with the gripper down.
pub fn reach(t: Vector3<f32>) -> Vector3<f32> {
    let r = kinematics::within_reach(&Vector3::new(t.x as f64, t.y as f64, t.z as f64));
    Vector3::new(r.x as f32, r.y as f32, r.z as f32)
}

impl GoalEnv for Fetch {
    fn spec(&self) -> EnvSpec {
        self.task.spec()
    }

    fn reset(&mut self, seed: u64) -> &Obs {
        self.sample(seed);
        self.t = 0;
        self.write_obs();
        &self.obs
    }

    fn step(&mut self, action: &[f32]) -> StepInfo {
        let a: [f32; 4] =
            std::array::from_fn(|i| action.get(i).copied().unwrap_or(0.0).clamp(-1.0, 1.0));
        // As Fetch: the target is the gripper's position now plus what
        // Fetch's gripper moves per unit of action (GRIP_STEP), and a
        // finger's target its opening now plus the fourth entry (clipped to
        // Fetch's control range), which the fingers approach as Fetch's do
        // (`fingers`). No box: only what the table (the pads stay above it)
        // and the arm's reach impose.
        let mut target = self.grip + Vector3::new(a[0], a[1], a[2]) * GRIP_STEP;
        target.z = target.z.max(GRIP_MIN_Z);
        let target = reach(target);
        let ctrl = if self.task.gripper_free() {
            let openings = self.finger_openings();
            self.finger_model.command(openings, a[3])
        } else {
            [0.0; 2]
        };
        self.advance(target, ctrl);
        self.t += 1;
        self.write_obs();
        let reward = self.compute_reward(&self.obs.achieved_goal, &self.obs.desired_goal);
        StepInfo {
            reward,
            terminated: false,
            truncated: self.t >= MAX_STEPS,
            is_success: reward == 0.0,
        }
    }

    fn obs(&self) -> &Obs {
        &self.obs
    }
}

#[cfg(test)]
mod tests;

pub struct BenchResult {
    pub steps_per_s: f64,
    pub allocs_per_step: f64,
    /// Of those, made inside rapier's own pipeline step (per env step).
    pub physics_allocs_per_step: f64,
    /// Microseconds of rapier's pipeline steps alone per env step (scene at rest).
    pub physics_us_per_step: f64,
}

/// Random actions for `seconds`, resets included in the time; `allocs`
/// reads a heap-allocation counter (steps between resets are counted).
pub fn bench(task: Task, seconds: f64, allocs: impl Fn() -> u64) -> BenchResult {
    let mut env = Fetch::new(task);
    let mut rng = SmallRng::seed_from_u64(7);
    let t = std::time::Instant::now();
    let (mut steps, mut step_allocs, mut seed) = (0u64, 0u64, 0u64);
    while t.elapsed().as_secs_f64() < seconds {
        env.reset(seed);
        seed += 1;
        for _ in 0..MAX_STEPS {
            let a: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let before = allocs();
            env.step(&a);
            step_allocs += allocs() - before;
            steps += 1;
        }
    }
    let steps_per_s = steps as f64 / t.elapsed().as_secs_f64();
    // The physics step alone, as many times as one env step calls it.
    env.reset(0);
    let before = allocs();
    let t = std::time::Instant::now();
    for _ in 0..1000 * SUBSTEPS {
        env.world.step_with_events(&StrikeBounce, &());
    }
    let physics_us_per_step = t.elapsed().as_secs_f64() * 1e6 / 1000.0;
    let physics = (allocs() - before) as f64 / 1000.0;
    BenchResult {
        steps_per_s,
        allocs_per_step: step_allocs as f64 / steps as f64,
        physics_allocs_per_step: physics,
        physics_us_per_step,
    }
}
