//! The run's learning curve as a PNG: test success (blue) and train
//! success (orange) against environment steps, from 0 to the budget; grid
//! lines every 0.25 of success and every tenth of the budget.

use sim::render::Canvas;

const W: f32 = 640.0;
const H: f32 = 360.0;
const PAD: f32 = 24.0;

/// Points are (env steps, test success, train success if known).
pub fn draw(points: &[(f64, f64, Option<f64>)], budget: f64) -> Vec<u8> {
    let mut c = Canvas::new(W as usize, H as usize);
    let x = |s: f64| PAD + (s / budget.max(1.0)).min(1.0) as f32 * (W - 2.0 * PAD);
    let y = |v: f64| H - PAD - v.clamp(0.0, 1.0) as f32 * (H - 2.0 * PAD);
    for k in 0..=4 {
        let v = y(k as f64 / 4.0);
        c.rect(PAD, v, W - PAD, v, [225, 225, 225]);
    }
    for k in 0..=10 {
        let u = x(budget * k as f64 / 10.0);
        c.rect(u, PAD, u, H - PAD, [235, 235, 235]);
    }
    c.rect(PAD, H - PAD, W - PAD, H - PAD, [0, 0, 0]);
    c.rect(PAD, PAD, PAD, H - PAD, [0, 0, 0]);
    let (blue, orange) = ([40, 90, 220], [240, 140, 20]);
    let train: Vec<(f32, f32)> = points
        .iter()
        .filter_map(|p| p.2.map(|t| (x(p.0), y(t))))
        .collect();
    for w in train.windows(2) {
        c.line(w[0], w[1], 1.0, orange);
    }
    let test: Vec<(f32, f32)> = points.iter().map(|p| (x(p.0), y(p.1))).collect();
    for w in test.windows(2) {
        c.line(w[0], w[1], 1.5, blue);
    }
    for p in &test {
        c.disc(p.0, p.1, 3.0, blue);
    }
    c.png()
}
