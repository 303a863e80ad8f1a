//! Episodes as an animated GIF: the arm, the object and the goal in 3-D
//! perspective from a camera beyond the table, looking back at the robot,
//! one frame per control step, with the episode, the step and whether the
//! task is achieved at that step written on each frame. Goals in the air
//! stand on a thin post to their shadow on the table, and the object casts
//! one too, so heights read at a glance.

use crate::arm::{CUBE_HALF, Fetch, PUCK_HALF_HEIGHT, PUCK_RADIUS, Snapshot, TABLE_TOP, Task};
use crate::{GoalEnv, Obs};
use plot::plotters::prelude::*;
use plot::{Area, FONT, err};

/// The picture's size in pixels.
pub const SIZE: (u32, u32) = (560, 420);
/// Milliseconds a frame shows; the last of an episode shows longer.
const STEP_MS: u32 = 80;
const END_MS: u32 = 1200;

type V3 = [f32; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: V3, b: V3) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn unit(a: V3) -> V3 {
    let n = dot(a, a).sqrt().max(1e-9);
    [a[0] / n, a[1] / n, a[2] / n]
}

/// A pinhole camera: where it is, its right, up and forward axes, and its
/// focal length in pixels.
struct Camera {
    eye: V3,
    right: V3,
    up: V3,
    forward: V3,
    focal: f32,
}

impl Camera {
    /// Beyond the table's far edge and to one side, above it, looking back
    /// at the robot, which faces it: aimed at the middle of `fit` (the
    /// table, the arm at its start, the highest goals) and as near as lets
    /// all of it show with a margin.
    fn framing(fit: &[V3]) -> Camera {
        let (lo, hi) = fit
            .iter()
            .fold(([f32::MAX; 3], [f32::MIN; 3]), |(lo, hi), p| {
                (
                    [lo[0].min(p[0]), lo[1].min(p[1]), lo[2].min(p[2])],
                    [hi[0].max(p[0]), hi[1].max(p[1]), hi[2].max(p[2])],
                )
            });
        let target = [0, 1, 2].map(|i| (lo[i] + hi[i]) / 2.0);
        let (azimuth, elevation) = (25f32.to_radians(), 28f32.to_radians());
        let fov = 40f32.to_radians();
        let at = |distance: f32| {
            let eye = [
                target[0] + distance * elevation.cos() * azimuth.cos(),
                target[1] + distance * elevation.cos() * azimuth.sin(),
                target[2] + distance * elevation.sin(),
            ];
            let forward = unit(sub(target, eye));
            let right = unit(cross(forward, [0.0, 0.0, 1.0]));
            Camera {
                eye,
                right,
                up: cross(right, forward),
                forward,
                focal: SIZE.1 as f32 / 2.0 / (fov / 2.0).tan(),
            }
        };
        let margin = 40;
        let fits = |cam: &Camera| {
            fit.iter().all(|p| {
                let (x, y) = cam.px(*p);
                (margin..SIZE.0 as i32 - margin).contains(&x)
                    && (margin + 30..SIZE.1 as i32 - margin).contains(&y)
            })
        };
        let mut distance = 0.8;
        while !fits(&at(distance)) && distance < 10.0 {
            distance *= 1.05;
        }
        at(distance)
    }

    /// What a task's camera must show: its table, its arm at the start, and
    /// the space above the table where goals may float.
    fn fit_points(task: Task, start: &Snapshot) -> Vec<V3> {
        let (centre, half) = task.table();
        let mut fit: Vec<V3> = [(-1., -1.), (1., -1.), (1., 1.), (-1., 1.)]
            .iter()
            .flat_map(|(sx, sy)| {
                let (x, y) = (centre[0] + sx * half[0], centre[1] + sy * half[1]);
                [[x, y, TABLE_TOP], [x, y, TABLE_TOP - 0.06]]
            })
            .collect();
        fit.extend(start.joints);
        fit.push([centre[0], centre[1], TABLE_TOP + 0.45]);
        fit
    }

    /// Pixel of a world point and its depth along the view (metres).
    fn project(&self, p: V3) -> ((i32, i32), f32) {
        let d = sub(p, self.eye);
        let z = dot(d, self.forward).max(1e-3);
        let x = SIZE.0 as f32 / 2.0 + self.focal * dot(d, self.right) / z;
        let y = SIZE.1 as f32 / 2.0 - self.focal * dot(d, self.up) / z;
        ((x.round() as i32, y.round() as i32), z)
    }

    fn px(&self, p: V3) -> (i32, i32) {
        self.project(p).0
    }

    /// Pixels a length of `metres` spans at depth `z`.
    fn scale(&self, metres: f32, z: f32) -> f32 {
        self.focal * metres / z
    }
}

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

const TABLE: [u8; 3] = [214, 206, 190];
const TABLE_EDGE: [u8; 3] = [160, 150, 132];
const ARM: [u8; 3] = [70, 70, 78];
const FINGER: [u8; 3] = [40, 90, 220];
const OBJECT: [u8; 3] = [215, 45, 40];
const GOAL: [u8; 3] = [20, 165, 60];
const SHADOW: [u8; 3] = [178, 170, 155];

fn polygon(c: &Area, pts: Vec<(i32, i32)>, col: RGBAColor) -> anyhow::Result<()> {
    c.draw(&Polygon::new(pts, col.filled())).map_err(err)
}

fn segment(c: &Area, a: (i32, i32), b: (i32, i32), width: u32, col: [u8; 3]) -> anyhow::Result<()> {
    c.draw(&PathElement::new(vec![a, b], rgb(col).stroke_width(width)))
        .map_err(err)
}

fn disc(c: &Area, p: (i32, i32), r: f32, col: RGBAColor) -> anyhow::Result<()> {
    c.draw(&Circle::new(p, r.max(1.5).round() as i32, col.filled()))
        .map_err(err)
}

/// A flat ellipse on the table under `p`, `radius` metres across.
fn shadow(c: &Area, cam: &Camera, p: V3, radius: f32) -> anyhow::Result<()> {
    let pts: Vec<(i32, i32)> = (0..16)
        .map(|k| {
            let a = k as f32 / 16.0 * std::f32::consts::TAU;
            cam.px([
                p[0] + radius * a.cos(),
                p[1] + radius * a.sin(),
                TABLE_TOP + 0.001,
            ])
        })
        .collect();
    polygon(c, pts, rgb(SHADOW).to_rgba())
}

/// The object as a box (a cube, or the puck's bounding cylinder as a box),
/// its faces that look at the camera shaded by which way they face.
fn object_box(c: &Area, cam: &Camera, centre: V3, half: V3) -> anyhow::Result<()> {
    let corner = |sx: f32, sy: f32, sz: f32| {
        [
            centre[0] + sx * half[0],
            centre[1] + sy * half[1],
            centre[2] + sz * half[2],
        ]
    };
    // (outward normal, its four corners' signs, shade).
    let faces: [(V3, [[f32; 3]; 4], f64); 6] = [
        (
            [0.0, 0.0, 1.0],
            [[-1., -1., 1.], [1., -1., 1.], [1., 1., 1.], [-1., 1., 1.]],
            1.0,
        ),
        (
            [0.0, 0.0, -1.0],
            [
                [-1., -1., -1.],
                [-1., 1., -1.],
                [1., 1., -1.],
                [1., -1., -1.],
            ],
            0.5,
        ),
        (
            [1.0, 0.0, 0.0],
            [[1., -1., -1.], [1., 1., -1.], [1., 1., 1.], [1., -1., 1.]],
            0.8,
        ),
        (
            [-1.0, 0.0, 0.0],
            [
                [-1., -1., -1.],
                [-1., -1., 1.],
                [-1., 1., 1.],
                [-1., 1., -1.],
            ],
            0.8,
        ),
        (
            [0.0, 1.0, 0.0],
            [[-1., 1., -1.], [-1., 1., 1.], [1., 1., 1.], [1., 1., -1.]],
            0.65,
        ),
        (
            [0.0, -1.0, 0.0],
            [
                [-1., -1., -1.],
                [1., -1., -1.],
                [1., -1., 1.],
                [-1., -1., 1.],
            ],
            0.65,
        ),
    ];
    for (normal, signs, shade) in faces {
        let mid = corner(normal[0], normal[1], normal[2]);
        if dot(normal, sub(cam.eye, mid)) <= 0.0 {
            continue;
        }
        let pts = signs
            .iter()
            .map(|s| cam.px(corner(s[0], s[1], s[2])))
            .collect();
        let col = OBJECT.map(|v| (v as f64 * shade).round() as u8);
        polygon(c, pts, rgb(col).to_rgba())?;
    }
    Ok(())
}

/// Something drawn in depth order, far first.
enum Item {
    Link(V3, V3, u32),
    Finger(V3),
    Object(V3),
    Goal(V3),
}

/// One frame: the table, shadows, then arm, fingers, object and goal from
/// far to near, and the caption.
fn draw_frame(
    c: &Area,
    task: Task,
    cam: &Camera,
    s: &Snapshot,
    caption: &Caption,
) -> anyhow::Result<()> {
    c.fill(&RGBColor(244, 246, 250)).map_err(err)?;
    let (centre, half) = task.table();
    let top =
        |sx: f32, sy: f32, z: f32| cam.px([centre[0] + sx * half[0], centre[1] + sy * half[1], z]);
    let t = TABLE_TOP;
    let legs = t - 0.06;
    // The table's two sides that face the camera (it sits at +x, +y), then its top.
    polygon(
        c,
        vec![
            top(1., -1., t),
            top(1., 1., t),
            top(1., 1., legs),
            top(1., -1., legs),
        ],
        rgb(TABLE_EDGE).to_rgba(),
    )?;
    polygon(
        c,
        vec![
            top(-1., 1., t),
            top(1., 1., t),
            top(1., 1., legs),
            top(-1., 1., legs),
        ],
        rgb(TABLE_EDGE).mix(0.8),
    )?;
    polygon(
        c,
        vec![
            top(-1., -1., t),
            top(1., -1., t),
            top(1., 1., t),
            top(-1., 1., t),
        ],
        rgb(TABLE).to_rgba(),
    )?;
    // The robot's body: a column from the shoulder down to the floor's
    // level at the table's feet.
    let shoulder = s.joints[0];
    let foot = [shoulder[0], shoulder[1], legs];
    let (_, z) = cam.project(shoulder);
    let torso = cam.scale(0.1, z).round().max(4.0) as u32;
    segment(c, cam.px(foot), cam.px(shoulder), torso, [150, 150, 158])?;
    let mut items: Vec<Item> = (0..7)
        .map(|i| Item::Link(s.joints[i], s.joints[i + 1], if i < 6 { 9 } else { 6 }))
        .collect();
    items.extend(s.fingers.iter().map(|f| Item::Finger(*f)));
    if task.has_object() {
        shadow(c, cam, s.object, 0.03)?;
        items.push(Item::Object(s.object));
    }
    shadow(c, cam, s.goal, 0.02)?;
    items.push(Item::Goal(s.goal));
    let depth = |i: &Item| match i {
        Item::Link(a, b, _) => {
            cam.project([
                (a[0] + b[0]) / 2.0,
                (a[1] + b[1]) / 2.0,
                (a[2] + b[2]) / 2.0,
            ])
            .1
        }
        Item::Finger(p) | Item::Object(p) | Item::Goal(p) => cam.project(*p).1,
    };
    items.sort_by(|a, b| depth(b).total_cmp(&depth(a)));
    for item in &items {
        match item {
            Item::Link(a, b, w) => {
                let z = depth(item);
                let width = (*w as f32 * 1.6 / z).round().max(2.0) as u32;
                segment(c, cam.px(*a), cam.px(*b), width, ARM)?;
                disc(c, cam.px(*b), width as f32 / 2.0, rgb(ARM).to_rgba())?;
            }
            Item::Finger(p) => {
                let (px, z) = cam.project(*p);
                disc(c, px, cam.scale(0.012, z), rgb(FINGER).to_rgba())?;
            }
            Item::Object(p) => {
                let half = if task == Task::Slide {
                    [PUCK_RADIUS, PUCK_RADIUS, PUCK_HALF_HEIGHT]
                } else {
                    [CUBE_HALF; 3]
                };
                object_box(c, cam, *p, half)?;
            }
            Item::Goal(p) => {
                if p[2] > TABLE_TOP + 0.03 {
                    segment(c, cam.px([p[0], p[1], TABLE_TOP]), cam.px(*p), 1, GOAL)?;
                }
                let (px, z) = cam.project(*p);
                disc(c, px, cam.scale(0.02, z), rgb(GOAL).mix(0.85))?;
            }
        }
    }
    caption.draw(c)
}

/// What a frame says.
struct Caption {
    title: String,
    step: usize,
    success: bool,
}

impl Caption {
    fn draw(&self, c: &Area) -> anyhow::Result<()> {
        let font = (FONT, 15).into_font().color(&BLACK);
        c.draw(&Text::new(self.title.clone(), (12, 10), font.clone()))
            .map_err(err)?;
        c.draw(&Text::new(
            format!("step {:>2} / {}", self.step, crate::arm::MAX_STEPS),
            (12, 32),
            font,
        ))
        .map_err(err)?;
        let (text, col) = if self.success {
            ("goal reached", GOAL)
        } else {
            ("goal not reached", [120, 120, 120])
        };
        c.draw(&Text::new(
            text,
            (12, 54),
            (FONT, 15).into_font().color(&rgb(col)),
        ))
        .map_err(err)?;
        // How far into the episode: a bar along the bottom.
        let w = (SIZE.0 as i32 - 24) * self.step as i32 / crate::arm::MAX_STEPS as i32;
        let y = SIZE.1 as i32 - 10;
        c.draw(&Rectangle::new(
            [(12, y), (12 + w, y + 3)],
            RGBColor(120, 120, 120).filled(),
        ))
        .map_err(err)
    }
}

/// A task's camera, framed once on its table and its arm at the start:
/// the GIFs and Gymnasium's `render()` draw every frame through it.
pub struct Renderer {
    task: Task,
    cam: Camera,
}

impl Renderer {
    pub fn new(task: Task) -> Renderer {
        let start = Fetch::new(task).snapshot();
        Renderer {
            task,
            cam: Camera::framing(&Camera::fit_points(task, &start)),
        }
    }

    /// The scene as RGB pixels, row by row, [`SIZE`] of them, captioned with
    /// `title`, the step and whether the goal is reached.
    pub fn frame(
        &self,
        s: &Snapshot,
        title: &str,
        step: usize,
        success: bool,
    ) -> anyhow::Result<Vec<u8>> {
        let caption = Caption {
            title: title.to_string(),
            step,
            success,
        };
        plot::frame(SIZE, |c| draw_frame(c, self.task, &self.cam, s, &caption))
    }
}

/// Plays one episode of `task` from each of `seeds` with actions from
/// `policy` and writes them, one after another, as a looping GIF to `out`;
/// returns whether each episode ended in success (its last step's, as the
/// evaluator counts it).
pub fn animate_episodes(
    task: Task,
    seeds: &[u64],
    out: &std::path::Path,
    mut policy: impl FnMut(&Obs) -> [f32; 4],
) -> anyhow::Result<Vec<bool>> {
    let mut env = Fetch::new(task);
    let renderer = Renderer::new(task);
    let mut frames = Vec::new();
    let mut outcomes = Vec::new();
    for (k, &seed) in seeds.iter().enumerate() {
        let mut obs = env.reset(seed).clone();
        let title = format!("{}, episode {} of {}", task.name(), k + 1, seeds.len());
        frames.push((renderer.frame(&env.snapshot(), &title, 0, false)?, STEP_MS));
        let mut success = false;
        for t in 1..=crate::arm::MAX_STEPS {
            let a = policy(&obs);
            success = env.step(&a).is_success;
            obs.clone_from(env.obs());
            let ms = if t == crate::arm::MAX_STEPS {
                END_MS
            } else {
                STEP_MS
            };
            frames.push((renderer.frame(&env.snapshot(), &title, t, success)?, ms));
        }
        outcomes.push(success);
    }
    plot::gif_file(out, SIZE, &frames)?;
    Ok(outcomes)
}

/// Bit flipping as a picture: one row of squares for the state and one for
/// the goal, a bit that already matches drawn in the goal's colour.
pub fn bitflip_frame(obs: &Obs, step: usize) -> anyhow::Result<Vec<u8>> {
    let n = obs.observation.len().max(1);
    plot::frame(SIZE, |c| {
        let font = (FONT, 15).into_font().color(&BLACK);
        let matched = obs.observation == obs.desired_goal;
        let title = format!(
            "bit flipping, n = {n}, step {step}{}",
            if matched { ", goal reached" } else { "" }
        );
        c.draw(&Text::new(title, (12, 12), font.clone()))
            .map_err(err)?;
        let cell = ((SIZE.0 as i32 - 24) / n as i32).clamp(2, 60);
        for (row, (label, bits)) in [("state", &obs.observation), ("goal", &obs.desired_goal)]
            .into_iter()
            .enumerate()
        {
            let y = 80 + row as i32 * (cell + 50);
            c.draw(&Text::new(label, (12, y - 22), font.clone()))
                .map_err(err)?;
            for (i, &b) in bits.iter().enumerate() {
                let x = 12 + i as i32 * cell;
                let on = b > 0.5;
                let same = obs.observation.get(i) == obs.desired_goal.get(i);
                let col = match (on, same) {
                    (true, true) => rgb(GOAL),
                    (true, false) => RGBColor(60, 60, 60),
                    (false, _) => RGBColor(235, 235, 235),
                };
                let inset = (cell / 10).max(1);
                c.draw(&Rectangle::new(
                    [(x + inset, y), (x + cell - inset, y + cell - 2 * inset)],
                    col.filled(),
                ))
                .map_err(err)?;
            }
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_camera_sees_the_table_and_the_robot() {
        for task in Task::ALL {
            let env = Fetch::new(task);
            let cam = Camera::framing(&Camera::fit_points(task, &env.snapshot()));
            let (centre, half) = task.table();
            let inside = |(x, y): (i32, i32)| {
                (0..SIZE.0 as i32).contains(&x) && (0..SIZE.1 as i32).contains(&y)
            };
            for (sx, sy) in [(-1., -1.), (1., -1.), (1., 1.), (-1., 1.)] {
                let p = [
                    centre[0] + sx * half[0],
                    centre[1] + sy * half[1],
                    TABLE_TOP,
                ];
                assert!(
                    inside(cam.px(p)),
                    "{task:?}: table corner {p:?} off the picture"
                );
            }
            for j in env.snapshot().joints {
                assert!(
                    inside(cam.px(j)),
                    "{task:?}: arm joint {j:?} off the picture"
                );
            }
            // Higher in the world is higher in the picture.
            let low = cam.px([centre[0], centre[1], TABLE_TOP]);
            let high = cam.px([centre[0], centre[1], TABLE_TOP + 0.2]);
            assert!(high.1 < low.1);
        }
    }

    #[test]
    fn frames_are_rgb_pictures_that_change_with_the_scene() {
        let (w, h) = SIZE;
        let mut env = Fetch::new(Task::Push);
        let renderer = Renderer::new(Task::Push);
        env.reset(1);
        let a = renderer.frame(&env.snapshot(), "push", 0, false).unwrap();
        env.reset(2);
        let b = renderer.frame(&env.snapshot(), "push", 0, false).unwrap();
        assert_eq!(a.len(), (w * h * 3) as usize);
        assert_ne!(a, b, "another goal and object, another picture");
        let mut bits = crate::BitFlip::new(8);
        let obs = bits.reset(3).clone();
        let px = bitflip_frame(&obs, 0).unwrap();
        assert_eq!(px.len(), (w * h * 3) as usize);
        assert!(px.iter().any(|&v| v < 100), "the bits are drawn");
    }

    #[test]
    fn an_episode_becomes_a_gif_with_a_frame_per_step() {
        let dir = std::env::temp_dir().join(format!("hs-animate-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let out = dir.join("e.gif");
        let mut ctl = crate::arm::scripted::Scripted::new();
        let task = Task::PickAndPlace;
        let won = animate_episodes(task, &[3], &out, |obs| ctl.act(task, obs)).unwrap();
        assert_eq!(won.len(), 1);
        let bytes = std::fs::read(&out).unwrap();
        assert_eq!(&bytes[..6], b"GIF89a");
        // Frames: the reset, then one per step.
        let frames = bytes.windows(2).filter(|w| w == &[0x21, 0xF9]).count();
        assert!(
            frames > crate::arm::MAX_STEPS,
            "{frames} graphic control blocks"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
