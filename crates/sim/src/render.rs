//! Renders an episode to a PNG sheet: a side view (x–z) above a top view
//! (x–y), one column per sampled time step; arm links dark grey, fingers
//! blue, object red, goal green, table light grey.

use crate::arm::{Fetch, Snapshot, TABLE_TOP, Task, scripted::Scripted};
use crate::{GoalEnv, Obs, png};

const W: usize = 220;
const H: usize = 170;

/// An RGB raster with a few drawing primitives (also used for learning curves).
pub struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Canvas {
    pub fn new(w: usize, h: usize) -> Self {
        Canvas {
            w,
            h,
            px: vec![255; w * h * 3],
        }
    }
    pub fn png(&self) -> Vec<u8> {
        png::encode(self.w as u32, self.h as u32, &self.px)
    }
    fn dot(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = (y as usize * self.w + x as usize) * 3;
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }
    pub fn disc(&mut self, x: f32, y: f32, r: f32, c: [u8; 3]) {
        let r = r.max(1.0);
        for dy in -(r as i64)..=(r as i64) {
            for dx in -(r as i64)..=(r as i64) {
                if (dx * dx + dy * dy) as f32 <= r * r {
                    self.dot(x as i64 + dx, y as i64 + dy, c);
                }
            }
        }
    }
    pub fn line(&mut self, a: (f32, f32), b: (f32, f32), r: f32, c: [u8; 3]) {
        let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()) as usize).max(1);
        for i in 0..=n {
            let t = i as f32 / n as f32;
            self.disc(a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t, r, c);
        }
    }
    pub fn rect(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, c: [u8; 3]) {
        for y in y0.min(y1) as i64..=y0.max(y1) as i64 {
            for x in x0.min(x1) as i64..=x0.max(x1) as i64 {
                self.dot(x, y, c);
            }
        }
    }
}

/// One panel: world (u, v) in metres onto pixels, `top` = panel's top-left.
struct View {
    ox: f32,
    oy: f32,
    u0: f32,
    v0: f32,
    scale: f32,
}

impl View {
    fn at(&self, u: f32, v: f32) -> (f32, f32) {
        (
            self.ox + (u - self.u0) * self.scale,
            self.oy + H as f32 - (v - self.v0) * self.scale,
        )
    }
}

fn draw(c: &mut Canvas, s: &Snapshot, view: &View, side: bool) {
    let pick = |p: [f32; 3]| {
        if side {
            view.at(p[0], p[2])
        } else {
            view.at(p[0], p[1])
        }
    };
    let (grey, dark, blue, red, green) = (
        [215, 215, 215],
        [70, 70, 70],
        [40, 90, 220],
        [220, 40, 40],
        [20, 170, 60],
    );
    if side {
        let (a, b) = (view.at(0.2, TABLE_TOP), view.at(1.4, 0.0));
        c.rect(a.0, a.1, b.0, b.1, grey);
    } else {
        let (a, b) = (view.at(0.2, 0.6), view.at(1.4, -0.6));
        c.rect(a.0, a.1, b.0, b.1, grey);
    }
    let g = pick(s.goal);
    c.line((g.0 - 5.0, g.1 - 5.0), (g.0 + 5.0, g.1 + 5.0), 1.0, green);
    c.line((g.0 - 5.0, g.1 + 5.0), (g.0 + 5.0, g.1 - 5.0), 1.0, green);
    for i in 0..7 {
        c.line(
            pick(s.joints[i]),
            pick(s.joints[i + 1]),
            if i < 6 { 3.0 } else { 2.0 },
            dark,
        );
    }
    let o = pick(s.object);
    c.disc(o.0, o.1, 0.025 * view.scale, red);
    for f in &s.fingers {
        let p = pick(*f);
        c.disc(p.0, p.1, 2.0, blue);
    }
}

/// Plays one scripted episode of `task` from `seed`; writes the sheet to
/// `out` and returns whether the episode ended in success.
pub fn render_scripted(
    task: Task,
    seed: u64,
    columns: usize,
    out: &std::path::Path,
) -> std::io::Result<bool> {
    let mut ctl = Scripted::new();
    render_episode(task, seed, columns, out, |obs| ctl.act(task, obs))
}

/// Plays one episode of `task` from `seed` with actions from `policy`
/// (a trained network, a script); writes the sheet to `out` and returns
/// whether the episode ended in success.
pub fn render_episode(
    task: Task,
    seed: u64,
    columns: usize,
    out: &std::path::Path,
    mut policy: impl FnMut(&Obs) -> [f32; 4],
) -> std::io::Result<bool> {
    let mut env = Fetch::new(task);
    let mut obs = env.reset(seed).clone();
    let mut frames = vec![env.snapshot()];
    let mut success = false;
    for _ in 0..crate::arm::MAX_STEPS {
        let a = policy(&obs);
        success = env.step(&a).is_success;
        obs = env.obs().clone();
        frames.push(env.snapshot());
    }
    let columns = columns.clamp(1, frames.len());
    let mut c = Canvas::new(W * columns, 2 * H);
    for k in 0..columns {
        let t = k * (frames.len() - 1) / (columns - 1).max(1);
        let ox = (k * W) as f32;
        let side = View {
            ox,
            oy: 0.0,
            u0: -0.1,
            v0: 0.0,
            scale: W as f32 / 1.6,
        };
        let top = View {
            ox,
            oy: H as f32,
            u0: -0.1,
            v0: -0.62,
            scale: W as f32 / 1.6,
        };
        draw(&mut c, &frames[t], &side, true);
        draw(&mut c, &frames[t], &top, false);
        // Progress bar under the side view: how far into the episode this column is.
        let len = (W - 20) as f32 * t as f32 / (frames.len() - 1) as f32;
        c.rect(
            ox + 10.0,
            H as f32 - 6.0,
            ox + 10.0 + len,
            H as f32 - 4.0,
            [120, 120, 120],
        );
        c.rect(
            ox + W as f32 - 1.0,
            0.0,
            ox + W as f32 - 1.0,
            (2 * H) as f32,
            [0, 0, 0],
        );
    }
    c.rect(0.0, H as f32, (W * columns) as f32, H as f32, [0, 0, 0]);
    std::fs::write(out, c.png())?;
    Ok(success)
}
