//! Evaluation reports: a terminal table, Markdown, and a bar chart.

use super::{Report, Suite};
use crate::metrics::{BestPossible, THRESHOLDS, Within};
use crate::plot::{BLACK, CHAR_HEIGHT, Canvas, Rgb, WHITE};

pub fn render_table(r: &Report) -> String {
    let mut s = format!("{} on {} test frames ({})\n", r.method, r.frames, r.run.display());
    if let Some(by) = &r.attacked_by {
        s += &format!("attacks: {by}\n");
    }
    let throttle = r.cases.iter().any(|c| c.throttle_mae.is_some());
    let column = if throttle { format!(" {:>13}", "throttle MAE") } else { String::new() };
    s += &format!("{:<12} {:>8} {:>8}{column}\n", "category", "MA %", "MAE");
    for suite in Suite::ALL {
        if let Some((ma, mae)) = r.category(suite) {
            let t = r.throttle_mae(suite).map_or(String::new(), |t| format!(" {t:>13.3}"));
            s += &format!("{:<12} {:>8.2} {:>8.2}{t}\n", suite.name(), ma, mae);
        }
    }
    s
}

pub fn render_markdown(r: &Report) -> String {
    let mut s = format!("# Evaluation of {} ({})\n\n{} test frames.\n\n", r.run.display(), r.method, r.frames);
    if let Some(by) = &r.attacked_by {
        s += &format!("FGSM/PGD images: {by}.\n\n");
    }
    if let Some(b) = &r.best_possible {
        s += &best_possible_line(b);
    }
    let throttle = r.cases.iter().any(|c| c.throttle_mae.is_some());
    s += if throttle {
        "| category | MA (%) | MAE | throttle MAE |\n|---|---|---|---|\n"
    } else {
        "| category | MA (%) | MAE |\n|---|---|---|\n"
    };
    for suite in Suite::ALL {
        if let Some((ma, mae)) = r.category(suite) {
            let t = r.throttle_mae(suite).map_or(String::new(), |t| format!(" {t:.3} |"));
            s += &format!("| {} | {ma:.2} | {mae:.2} |{t}\n", suite.name());
        }
    }
    let within: Vec<_> =
        Suite::ALL.into_iter().filter_map(|s| Some((s.name().to_string(), Some(r.within(s)?)))).collect();
    if !within.is_empty() {
        s += "\nAccuracy (%) within each error threshold (e = 15 |prediction − label|); MA is their mean.\n\n";
        s += &within_table("category", &within);
    }
    s += if throttle {
        "\n## Cases\n\n| suite | case | MA (%) | MAE | throttle MAE |\n|---|---|---|---|---|\n"
    } else {
        "\n## Cases\n\n| suite | case | MA (%) | MAE |\n|---|---|---|---|\n"
    };
    for c in &r.cases {
        let t = c.throttle_mae.map_or(String::new(), |t| format!(" {t:.3} |"));
        s += &format!("| {} | {} | {:.2} | {:.2} |{t}\n", c.suite.name(), c.name, c.ma, c.mae);
    }
    s
}

/// What [`BestPossible`] means, as a paragraph.
pub fn best_possible_line(b: &BestPossible) -> String {
    format!(
        "The best possible on these frames: MA {:.2} %, MAE {:.2}. Their labels depend on a lookahead the \
         image does not show (synthetic frames), so no model does better on clean frames.\n\n",
        b.ma, b.mae
    )
}

/// A table of accuracies within each error threshold, one row per (label, accuracies; `-` where
/// not recorded), under a first column named `first`.
pub fn within_table(first: &str, rows: &[(String, Option<Within>)]) -> String {
    let mut s = format!("| {first} |");
    for t in THRESHOLDS {
        s += &format!(" e ≤ {t} |");
    }
    s += &format!("\n|---|{}\n", "---|".repeat(THRESHOLDS.len()));
    for (label, within) in rows {
        s += &format!("| {label} |");
        match within {
            Some(within) => within.iter().for_each(|w| s += &format!(" {w:.1} |")),
            None => s += &" - |".repeat(THRESHOLDS.len()),
        }
        s += "\n";
    }
    s
}

const BAR: Rgb = [70, 110, 180];
const CATEGORY_BAR: Rgb = [200, 90, 60];

/// MA per category and, for Single and Unseen, per op or corruption (mean over its five levels),
/// as horizontal bars.
pub fn render_chart(r: &Report) -> Canvas {
    let mut rows: Vec<(String, f64, Rgb)> = Vec::new();
    for suite in Suite::ALL {
        if let Some((ma, mae)) = r.category(suite) {
            rows.push((format!("{} (mae {mae:.1})", suite.name()), ma, CATEGORY_BAR));
        }
    }
    // Single ops and Unseen corruptions: one bar each, the mean over their five levels.
    rows.extend(r.by_perturbation().into_iter().map(|(_, name, ma)| (name, ma, BAR)));
    let (label_w, bar_w, row_h, top) = (190, 400, 16, 36);
    let mut canvas = Canvas::new(label_w + bar_w + 70, top + rows.len() * row_h + 24, WHITE);
    canvas.text(8, 8, &format!("MA (%) of {} on {} test frames", r.method, r.frames), BLACK, 2);
    let axis_y = top + rows.len() * row_h + 4;
    for pct in [0, 25, 50, 75, 100] {
        let x = label_w + pct * bar_w / 100;
        canvas.fill_rect(x, top, 1, rows.len() * row_h, [220, 220, 220]);
        canvas.text(x.saturating_sub(6), axis_y, &pct.to_string(), BLACK, 1);
    }
    for (i, (name, ma, colour)) in rows.iter().enumerate() {
        let y = top + i * row_h;
        canvas.text(8, y + (row_h - CHAR_HEIGHT) / 2, name, BLACK, 1);
        let len = ((ma / 100.0) * bar_w as f64).round().clamp(0.0, bar_w as f64) as usize;
        canvas.fill_rect(label_w, y + 2, len, row_h - 4, *colour);
        canvas.text(label_w + len + 4, y + (row_h - CHAR_HEIGHT) / 2, &format!("{ma:.1}"), BLACK, 1);
    }
    canvas
}
