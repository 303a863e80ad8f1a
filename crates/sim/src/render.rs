//! Renders an episode to a PNG sheet: a side view (x–z) above a top view
//! (x–y), one column per sampled time step; arm links dark grey, fingers
//! blue, object red, goal green, table light grey.

use crate::arm::{Fetch, Snapshot, TABLE_TOP, Task, scripted::Scripted};
use crate::{GoalEnv, Obs};
use plot::plotters::prelude::*;
use plot::{Area, FONT, err};

type Px = (i32, i32);

const W: usize = 220;
const H: usize = 170;

/// One panel: world (u, v) in metres onto pixels, `top` = panel's top-left.
struct View {
    ox: f32,
    oy: f32,
    u0: f32,
    v0: f32,
    scale: f32,
}

impl View {
    fn at(&self, u: f32, v: f32) -> Px {
        (
            (self.ox + (u - self.u0) * self.scale).round() as i32,
            (self.oy + H as f32 - (v - self.v0) * self.scale).round() as i32,
        )
    }
}

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

fn rect(c: &Area, a: Px, b: Px, col: [u8; 3]) -> anyhow::Result<()> {
    c.draw(&Rectangle::new([a, b], rgb(col).filled()))
        .map_err(err)
}

fn line(c: &Area, a: Px, b: Px, width: u32, col: [u8; 3]) -> anyhow::Result<()> {
    c.draw(&PathElement::new(vec![a, b], rgb(col).stroke_width(width)))
        .map_err(err)
}

fn disc(c: &Area, p: Px, r: f32, col: [u8; 3]) -> anyhow::Result<()> {
    c.draw(&Circle::new(
        p,
        r.max(1.0).round() as i32,
        rgb(col).filled(),
    ))
    .map_err(err)
}

fn draw(c: &Area, s: &Snapshot, task: Task, view: &View, side: bool) -> anyhow::Result<()> {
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
    let (centre, half) = task.table();
    let (x0, x1) = (centre[0] - half[0], centre[0] + half[0]);
    if side {
        rect(c, view.at(x0, TABLE_TOP), view.at(x1, 0.0), grey)?;
    } else {
        let (y0, y1) = (centre[1] - half[1], centre[1] + half[1]);
        rect(c, view.at(x0, y1), view.at(x1, y0), grey)?;
    }
    let g = pick(s.goal);
    line(c, (g.0 - 5, g.1 - 5), (g.0 + 5, g.1 + 5), 2, green)?;
    line(c, (g.0 - 5, g.1 + 5), (g.0 + 5, g.1 - 5), 2, green)?;
    for i in 0..7 {
        let width = if i < 6 { 6 } else { 4 };
        line(c, pick(s.joints[i]), pick(s.joints[i + 1]), width, dark)?;
    }
    disc(c, pick(s.object), 0.025 * view.scale, red)?;
    for f in &s.fingers {
        disc(c, pick(*f), 2.0, blue)?;
    }
    Ok(())
}

/// Plays one scripted episode of `task` from `seed`; writes the sheet to
/// `out` and returns whether the episode ended in success.
pub fn render_scripted(
    task: Task,
    seed: u64,
    columns: usize,
    out: &std::path::Path,
) -> anyhow::Result<bool> {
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
) -> anyhow::Result<bool> {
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
    let size = ((W * columns) as u32, (2 * H) as u32);
    plot::png_file(out, size, |c| sheet(c, task, &frames, columns))?;
    Ok(success)
}

/// The sheet's columns: `columns` frames evenly spread over the episode.
fn sheet(c: &Area, task: Task, frames: &[Snapshot], columns: usize) -> anyhow::Result<()> {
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
        draw(c, &frames[t], task, &side, true)?;
        draw(c, &frames[t], task, &top, false)?;
        let x = ox as i32;
        c.draw(&Text::new(format!("t = {t}"), (x + 8, 6), (FONT, 13)))
            .map_err(err)?;
        // Progress bar under the side view: how far into the episode this column is.
        let len = (W - 20) as i32 * t as i32 / (frames.len() - 1) as i32;
        let bar = H as i32 - 6;
        rect(c, (x + 10, bar), (x + 10 + len, bar + 2), [120, 120, 120])?;
        let right = x + W as i32 - 1;
        line(c, (right, 0), (right, 2 * H as i32), 1, [0, 0, 0])?;
    }
    line(
        c,
        (0, H as i32),
        ((W * columns) as i32, H as i32),
        1,
        [0, 0, 0],
    )?;
    Ok(())
}
