//! The comparison as Markdown (the paper's main table, best of each column in bold, and the gap
//! each method closes), CSV, and a grouped bar chart.

use super::Comparison;
use crate::eval::Suite;
use crate::plot::{BLACK, CHAR_HEIGHT, CHAR_WIDTH, Canvas, PALETTE, WHITE};

/// The best row index of each (suite, MA or MAE) column: highest MA, lowest MAE.
fn best(c: &Comparison, suite: Suite, ma: bool) -> Option<usize> {
    let values: Vec<(usize, f64)> = c
        .rows
        .iter()
        .enumerate()
        .filter_map(|(i, r)| r.report.category(suite).map(|(a, e)| (i, if ma { a } else { -e })))
        .collect();
    values.into_iter().max_by(|a, b| a.1.total_cmp(&b.1)).map(|(i, _)| i)
}

fn optional(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".to_string(), |v| format!("{v:.digits$}"))
}

pub fn render_markdown(c: &Comparison) -> String {
    let frames: Vec<String> = c.rows.iter().map(|r| r.report.frames.to_string()).collect();
    let mut s = String::from("# Comparison\n\n");
    s += &format!(
        "Test frames per method: {}. MA (%): higher is better; MAE: lower is better; the best of each \
         column is in bold. Time per epoch: the median over the run's epochs after the first (which \
         compiles every pipeline), or the first alone.\n\n",
        frames.join(", ")
    );
    let mut best_possible: Vec<_> = c.rows.iter().filter_map(|r| r.report.best_possible).collect();
    best_possible.dedup();
    if let [b] = best_possible[..] {
        s += &crate::eval::best_possible_line(&b);
    }
    s += "| method |";
    for suite in &c.suites {
        s += &format!(" {0} MA | {0} MAE |", suite.name());
    }
    s += " epochs | s/epoch | img/s |\n|---|";
    s += &"---|---|".repeat(c.suites.len());
    s += "---|---|---|\n";
    for (i, r) in c.rows.iter().enumerate() {
        s += &format!("| {} |", r.name);
        for &suite in &c.suites {
            for (ma, value) in
                [(true, r.report.category(suite).map(|v| v.0)), (false, r.report.category(suite).map(|v| v.1))]
            {
                let text = optional(value, 2);
                s += &if best(c, suite, ma) == Some(i) { format!(" **{text}** |") } else { format!(" {text} |") };
            }
        }
        s +=
            &format!(" {} | {} | {} |\n", r.epochs, optional(r.seconds_per_epoch, 1), optional(r.images_per_second, 1));
    }
    let perturbed: Vec<Suite> = c.suites.iter().copied().filter(|&s| s != Suite::Clean).collect();
    if c.rows.iter().any(|r| r.report.method == "standard") && !perturbed.is_empty() {
        s += "\n## Gap closed\n\nThe share of Standard's loss under each category (its clean MA minus its MA \
              there) that a method wins back: (MA − MA_standard) / (MA_standard(clean) − MA_standard); `-` where \
              Standard loses less than 1 MA point.\n\n";
        s += "| method |";
        for suite in &perturbed {
            s += &format!(" {} |", suite.name());
        }
        s += "\n|---|";
        s += &"---|".repeat(perturbed.len());
        s += "\n";
        for r in &c.rows {
            s += &format!("| {} |", r.name);
            for &suite in &perturbed {
                s += &format!(
                    " {} |",
                    c.gap_closed(r, suite).map_or("-".to_string(), |g| format!("{:.0}%", (100.0 * g).round() + 0.0))
                );
            }
            s += "\n";
        }
    }
    s + &clean_within(c) + &by_perturbation(c)
}

/// Each method's clean accuracy within each error threshold: which errors a clean deficit is.
fn clean_within(c: &Comparison) -> String {
    let rows: Vec<_> = c.rows.iter().map(|r| (r.name.clone(), r.report.within(Suite::Clean))).collect();
    if rows.iter().all(|(_, w)| w.is_none()) {
        return String::new();
    }
    let mut s = "\n## Clean accuracy by error threshold\n\nAccuracy (%) on the clean test frames within each \
                 threshold (e = 15 |prediction − label|); clean MA is their mean.\n\n"
        .to_string()
        + &crate::eval::within_table("method", &rows);
    if rows.iter().any(|(_, w)| w.is_none()) {
        s += "\n`-`: evaluated by a version that did not record them; remove that run's \
              `compare-evaluation.json` to evaluate it again.\n";
    }
    s
}

/// MA of each method per Single op and Unseen corruption (mean over the levels) and per
/// Combined or attack case, the best of each row in bold: where the category means come from.
fn by_perturbation(c: &Comparison) -> String {
    let tables: Vec<Vec<(Suite, String, f64)>> = c.rows.iter().map(|r| r.report.by_perturbation()).collect();
    let Some(first) = tables.first().filter(|t| !t.is_empty()) else {
        return String::new();
    };
    let mut s = String::from(
        "\n## By perturbation\n\nMA (%) per Single op and Unseen corruption (the mean over its five \
         levels) and per Combined or attack case; the best of each row in bold.\n\n| suite | case |",
    );
    for r in &c.rows {
        s += &format!(" {} |", r.name);
    }
    s += "\n|---|---|";
    s += &"---|".repeat(c.rows.len());
    s += "\n";
    for (suite, name, _) in first {
        let values: Vec<Option<f64>> =
            tables.iter().map(|t| t.iter().find(|(s, n, _)| s == suite && n == name).map(|&(_, _, ma)| ma)).collect();
        let best = values.iter().flatten().copied().fold(f64::NEG_INFINITY, f64::max);
        s += &format!("| {} | {name} |", suite.name());
        for v in values {
            let text = optional(v, 1);
            s += &if v == Some(best) { format!(" **{text}** |") } else { format!(" {text} |") };
        }
        s += "\n";
    }
    s
}

pub fn render_csv(c: &Comparison) -> String {
    let mut s = String::from("method,run,test_frames,epochs,seconds_per_epoch,images_per_s");
    for suite in &c.suites {
        s += &format!(",{0}_ma,{0}_mae", suite.name());
    }
    s += "\n";
    for r in &c.rows {
        s += &format!(
            "{},{},{},{},{},{}",
            r.name,
            r.report.run.display(),
            r.report.frames,
            r.epochs,
            r.seconds_per_epoch.map_or(String::new(), |v| format!("{v:.3}")),
            r.images_per_second.map_or(String::new(), |v| format!("{v:.2}"))
        );
        for &suite in &c.suites {
            match r.report.category(suite) {
                Some((ma, mae)) => s += &format!(",{ma:.4},{mae:.4}"),
                None => s += ",,",
            }
        }
        s += "\n";
    }
    s
}

/// MA per category as grouped vertical bars (one bar per method, with its value), a legend, and
/// below them MA per perturbation (the rows of the Markdown's last table) as horizontal bars,
/// one per method.
pub fn render_chart(c: &Comparison) -> Canvas {
    let methods = c.rows.len().max(1);
    let (bar_w, gap, left, top, plot_h) = (22, 26, 36, 48, 240);
    let group_w = methods * bar_w + gap;
    let legend_w = 16 + c.rows.iter().map(|r| r.name.len()).max().unwrap_or(0) * CHAR_WIDTH;
    let cases = c.rows.first().map(|r| r.report.by_perturbation()).unwrap_or_default();
    let (label_w, cases_bar_w, bar_h, case_gap) = (150, 320, 5, 6);
    let case_h = methods * bar_h + case_gap;
    let cases_top = top + plot_h + 56;
    let width = (left + c.suites.len().max(1) * group_w + legend_w + 24).max(label_w + cases_bar_w + 60);
    let height = if cases.is_empty() { top + plot_h + 40 } else { cases_top + 24 + cases.len() * case_h + 24 };
    let mut canvas = Canvas::new(width, height, WHITE);
    canvas.text(8, 8, "MA (%) by category", BLACK, 2);
    let y_of = |ma: f64| top + plot_h - ((ma / 100.0).clamp(0.0, 1.0) * plot_h as f64).round() as usize;
    for pct in [0, 25, 50, 75, 100] {
        let y = y_of(pct as f64);
        canvas.fill_rect(left, y, c.suites.len() * group_w, 1, [220, 220, 220]);
        canvas.text(6, y.saturating_sub(CHAR_HEIGHT / 2), &pct.to_string(), BLACK, 1);
    }
    for (g, &suite) in c.suites.iter().enumerate() {
        let x0 = left + g * group_w + gap / 2;
        for (m, row) in c.rows.iter().enumerate() {
            let Some((ma, _)) = row.report.category(suite) else { continue };
            let x = x0 + m * bar_w;
            let y = y_of(ma);
            canvas.fill_rect(x + 1, y, bar_w - 2, top + plot_h - y, PALETTE[m % PALETTE.len()]);
            let label = format!("{ma:.0}");
            canvas.text(
                x + (bar_w.saturating_sub(label.len() * CHAR_WIDTH)) / 2,
                y.saturating_sub(CHAR_HEIGHT + 2),
                &label,
                BLACK,
                1,
            );
        }
        let name = suite.name();
        let label_x = x0 + (methods * bar_w).saturating_sub(name.len() * CHAR_WIDTH) / 2;
        canvas.text(label_x, top + plot_h + 8, name, BLACK, 1);
    }
    let legend_x = left + c.suites.len() * group_w + 12;
    for (m, row) in c.rows.iter().enumerate() {
        let y = top + m * 14;
        canvas.fill_rect(legend_x, y, 10, 10, PALETTE[m % PALETTE.len()]);
        canvas.text(legend_x + 14, y + 2, &row.name, BLACK, 1);
    }
    if !cases.is_empty() {
        draw_cases(&mut canvas, c, &cases, (label_w, cases_bar_w, bar_h, case_h), cases_top);
    }
    canvas
}

/// MA per perturbation: a label and one horizontal bar per method for each case of `cases`.
fn draw_cases(
    canvas: &mut Canvas,
    c: &Comparison,
    cases: &[(Suite, String, f64)],
    (label_w, bar_w, bar_h, case_h): (usize, usize, usize, usize),
    top: usize,
) {
    canvas.text(8, top, "MA (%) by perturbation", BLACK, 2);
    let tables: Vec<_> = c.rows.iter().map(|r| r.report.by_perturbation()).collect();
    let y0 = top + 24;
    let axis_y = y0 + cases.len() * case_h;
    for pct in [0, 25, 50, 75, 100] {
        let x = label_w + pct * bar_w / 100;
        canvas.fill_rect(x, y0, 1, cases.len() * case_h, [220, 220, 220]);
        canvas.text(x.saturating_sub(6), axis_y + 4, &pct.to_string(), BLACK, 1);
    }
    for (i, (suite, name, _)) in cases.iter().enumerate() {
        let y = y0 + i * case_h;
        let label = if name.starts_with(suite.name()) { name.clone() } else { format!("{} {name}", suite.name()) };
        canvas.text(8, y + (tables.len() * bar_h).saturating_sub(CHAR_HEIGHT) / 2, &label, BLACK, 1);
        for (m, table) in tables.iter().enumerate() {
            let Some(&(_, _, ma)) = table.iter().find(|(s, n, _)| s == suite && n == name) else { continue };
            let len = ((ma / 100.0).clamp(0.0, 1.0) * bar_w as f64).round() as usize;
            canvas.fill_rect(label_w, y + m * bar_h, len, bar_h - 1, PALETTE[m % PALETTE.len()]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::compare::Row;
    use crate::eval::{CaseResult, Report};

    fn row(name: &str, cases: &[(Suite, &str, f64)]) -> Row {
        let cases = cases
            .iter()
            .map(|&(suite, name, ma)| CaseResult {
                suite,
                name: name.into(),
                ma,
                mae: 1.0,
                within: None,
                throttle_mae: None,
            })
            .collect();
        let report =
            Report { run: name.into(), method: name.into(), frames: 16, cases, attacked_by: None, best_possible: None };
        Row { name: name.into(), report, epochs: 1, seconds_per_epoch: None, images_per_second: None }
    }

    /// Clean accuracies by threshold: a method evaluated before they were recorded gets dashes
    /// and the way to evaluate it again; with none recorded the section is left out.
    #[test]
    fn clean_accuracies_by_threshold_mark_what_was_not_recorded() {
        let mut a = row("a", &[(Suite::Clean, "clean", 80.0)]);
        a.report.cases[0].within = Some([10.0, 20.0, 80.0, 90.0, 100.0, 100.0]);
        let b = row("b", &[(Suite::Clean, "clean", 70.0)]);
        let both = clean_within(&Comparison { rows: vec![a, b.clone()], suites: vec![Suite::Clean] });
        assert!(both.contains("| a | 10.0 | 20.0 | 80.0 | 90.0 | 100.0 | 100.0 |"), "{both}");
        assert!(both.contains("| b | - | - | - | - | - | - |") && both.contains("compare-evaluation.json"), "{both}");
        assert_eq!(clean_within(&Comparison { rows: vec![b], suites: vec![Suite::Clean] }), "");
    }

    /// Levels of a Single op average into one row; attack radii and Combined cases stay apart;
    /// the best of each row is bold, worked by hand.
    #[test]
    fn the_per_perturbation_table_averages_levels_and_marks_the_best() {
        let a = row(
            "a",
            &[
                (Suite::Clean, "clean", 80.0),
                (Suite::Single, "blur@1", 60.0),
                (Suite::Single, "blur@2", 40.0),
                (Suite::Combined, "combined_1", 30.0),
                (Suite::Fgsm, "fgsm@0.01", 20.0),
                (Suite::Fgsm, "fgsm@0.05", 10.0),
            ],
        );
        let b = row(
            "b",
            &[
                (Suite::Clean, "clean", 70.0),
                (Suite::Single, "blur@1", 70.0),
                (Suite::Single, "blur@2", 50.0),
                (Suite::Combined, "combined_1", 25.0),
                (Suite::Fgsm, "fgsm@0.01", 20.0),
                (Suite::Fgsm, "fgsm@0.05", 15.0),
            ],
        );
        let table = by_perturbation(&Comparison { rows: vec![a, b], suites: vec![Suite::Clean, Suite::Single] });
        let rows: Vec<&str> = table.lines().filter(|l| l.starts_with("| ") && !l.starts_with("| suite")).collect();
        assert_eq!(
            rows,
            [
                "| single | blur | 50.0 | **60.0** |",
                "| combined | combined_1 | **30.0** | 25.0 |",
                "| fgsm | fgsm@0.01 | **20.0** | **20.0** |",
                "| fgsm | fgsm@0.05 | 10.0 | **15.0** |",
            ]
        );
    }
}
