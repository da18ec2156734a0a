//! The comparison as Markdown (the paper's main table, best of each column in bold, the gap
//! each method closes, and over seeds each mean with its standard error and which differences
//! the frames resolve), CSV, and a grouped bar chart.

use super::{Comparison, Group};
use crate::eval::Suite;
use crate::plot::{BLACK, CHAR_HEIGHT, CHAR_WIDTH, Canvas, PALETTE, WHITE};

/// The best method's index of each (suite, MA or MAE) column: highest mean MA, lowest mean MAE.
fn best(c: &Comparison, groups: &[Group], suite: Suite, ma: bool) -> Option<usize> {
    let values: Vec<(usize, f64)> = groups
        .iter()
        .enumerate()
        .filter_map(|(i, g)| c.category(g, suite).map(|(a, e)| (i, if ma { a.mean } else { -e.mean })))
        .collect();
    values.into_iter().max_by(|a, b| a.1.total_cmp(&b.1)).map(|(i, _)| i)
}

fn optional(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".to_string(), |v| format!("{v:.digits$}"))
}

/// Whether some method has runs over several seeds.
fn over_seeds(groups: &[Group]) -> bool {
    groups.iter().any(|g| g.rows.len() > 1)
}

pub fn render_markdown(c: &Comparison) -> String {
    let groups = c.groups();
    let mut frames: Vec<String> = c.rows.iter().map(|r| r.report.frames.to_string()).collect();
    frames.dedup();
    let mut s = String::from("# Comparison\n\n");
    s += &format!(
        "Test frames per method: {}. MA (%): higher is better; MAE: lower is better; the best of each \
         column is in bold. Time per epoch: the median over the run's epochs after the first (which \
         compiles every pipeline), or the first alone.\n\n",
        frames.join(", ")
    );
    if over_seeds(&groups) {
        let seeds: Vec<String> = groups[0].rows.iter().filter_map(|r| r.seed).map(|s| s.to_string()).collect();
        s += &format!(
            "Each method trained once per seed ({}): figures are the mean over its seeds ± the standard \
             error of that mean (the spread of the seeds over the square root of their number).\n\n",
            seeds.join(", ")
        );
    }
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
    for (i, g) in groups.iter().enumerate() {
        s += &format!("| {} |", g.name);
        for &suite in &c.suites {
            let figures = c.category(g, suite);
            for (ma, value) in [(true, figures.map(|v| v.0)), (false, figures.map(|v| v.1))] {
                let text = value.map_or("-".to_string(), |v| v.text(2));
                s += &if best(c, &groups, suite, ma) == Some(i) {
                    format!(" **{text}** |")
                } else {
                    format!(" {text} |")
                };
            }
        }
        let epochs = g.rows[0].epochs;
        s +=
            &format!(" {epochs} | {} | {} |\n", optional(g.seconds_per_epoch(), 1), optional(g.images_per_second(), 1));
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
        for g in &groups {
            s += &format!("| {} |", g.name);
            for &suite in &perturbed {
                let text = c.gap(g, suite).map_or("-".to_string(), |e| {
                    let pct = |v: f64| (100.0 * v).round() + 0.0;
                    match e.se {
                        Some(se) => format!("{:.0}% ± {:.0}%", pct(e.mean), pct(se)),
                        None => format!("{:.0}%", pct(e.mean)),
                    }
                });
                s += &format!(" {text} |");
            }
            s += "\n";
        }
    }
    s + &paired(c, &groups) + &clean_within(c) + &by_perturbation(c)
}

/// Each method's MA against the reference method's (AutoJoin where it is compared, else the
/// first) on the same test frames: the mean of the frames' differences ± its standard error
/// over the frames, starred where at least twice that.
fn paired(c: &Comparison, groups: &[Group]) -> String {
    let Some(reference) = groups.iter().find(|g| g.name == "autojoin").or(groups.first()) else {
        return String::new();
    };
    let others: Vec<&Group> = groups.iter().filter(|g| g.name != reference.name).collect();
    let any = others.iter().any(|g| c.suites.iter().any(|&s| c.paired(reference, g, s).is_some()));
    if !any {
        return String::new();
    }
    let mut s = format!(
        "\n## Paired on the same frames\n\n{0}'s MA minus each method's: per test frame, its share of MA \
         (100 × the thresholds its error is within, over six) under {0} less under the method, averaged over \
         the category's cases and the seeds both ran; then the mean over the frames ± its standard error. \
         `*`: at least twice the error — a difference these frames resolve (about 95%); without a star the \
         frames cannot tell the two apart.\n\n| {0} against |",
        reference.name
    );
    for suite in &c.suites {
        s += &format!(" {} |", suite.name());
    }
    s += "\n|---|";
    s += &"---|".repeat(c.suites.len());
    s += "\n";
    for g in others {
        s += &format!("| {} |", g.name);
        for &suite in &c.suites {
            s += &format!(" {} |", c.paired(reference, g, suite).map_or("-".to_string(), |p| p.text()));
        }
        s += "\n";
    }
    s
}

/// Each method's clean accuracy within each error threshold: which errors a clean deficit is.
fn clean_within(c: &Comparison) -> String {
    let rows: Vec<_> = c.rows.iter().map(|r| (row_label(r), r.report.within(Suite::Clean))).collect();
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

/// A run's name: the method's, with its seed where there are several.
fn row_label(r: &super::Row) -> String {
    r.seed.map_or(r.name.clone(), |s| format!("{} seed {s}", r.name))
}

/// Each method's MA per perturbation (the mean over its seeds).
fn group_by_perturbation(g: &Group) -> Vec<(Suite, String, f64)> {
    let tables: Vec<_> = g.rows.iter().map(|r| r.report.by_perturbation()).collect();
    let mut out = tables[0].clone();
    for (suite, name, ma) in &mut out {
        let values: Vec<f64> =
            tables.iter().filter_map(|t| t.iter().find(|(s, n, _)| s == suite && n == name).map(|e| e.2)).collect();
        *ma = values.iter().sum::<f64>() / values.len() as f64;
    }
    out
}

/// MA of each method per Single op, Unseen corruption and lighting change (mean over the
/// levels) and per Combined or attack case, the best of each row in bold: where the category
/// means come from.
fn by_perturbation(c: &Comparison) -> String {
    let groups = c.groups();
    let tables: Vec<Vec<(Suite, String, f64)>> = groups.iter().map(group_by_perturbation).collect();
    let Some(first) = tables.first().filter(|t| !t.is_empty()) else {
        return String::new();
    };
    let mut s = String::from(
        "\n## By perturbation\n\nMA (%) per Single op, Unseen corruption and lighting change (the mean over its five \
         levels) and per Combined or attack case; the best of each row in bold.\n\n| suite | case |",
    );
    for g in &groups {
        s += &format!(" {} |", g.name);
    }
    s += "\n|---|---|";
    s += &"---|".repeat(groups.len());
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

/// One line per run (each seed its own), its figures as measured.
pub fn render_csv(c: &Comparison) -> String {
    let mut s = String::from("method,seed,run,test_frames,epochs,seconds_per_epoch,images_per_s");
    for suite in &c.suites {
        s += &format!(",{0}_ma,{0}_mae", suite.name());
    }
    s += "\n";
    for r in &c.rows {
        s += &format!(
            "{},{},{},{},{},{},{}",
            r.name,
            r.seed.map_or(String::new(), |v| v.to_string()),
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

/// MA per category as grouped vertical bars (one bar per method, with its value; over seeds the
/// mean, with a bar of ± its standard error), a legend, and below them MA per perturbation (the
/// rows of the Markdown's last table) as horizontal bars, one per method.
pub fn render_chart(c: &Comparison) -> Canvas {
    let groups = c.groups();
    let methods = groups.len().max(1);
    let (bar_w, gap, left, top, plot_h) = (22, 26, 36, 48, 240);
    let group_w = methods * bar_w + gap;
    let legend_w = 16 + groups.iter().map(|g| g.name.len()).max().unwrap_or(0) * CHAR_WIDTH;
    let cases = groups.first().map(group_by_perturbation).unwrap_or_default();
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
        for (m, group) in groups.iter().enumerate() {
            let Some((ma, _)) = c.category(group, suite) else { continue };
            let x = x0 + m * bar_w;
            let y = y_of(ma.mean);
            canvas.fill_rect(x + 1, y, bar_w - 2, top + plot_h - y, PALETTE[m % PALETTE.len()]);
            let mut label_y = y;
            if let Some(se) = ma.se {
                // The error bar: a line from mean - se to mean + se with caps, in black.
                let (hi, lo) = (y_of(ma.mean + se), y_of(ma.mean - se));
                let mid = x + bar_w / 2;
                canvas.fill_rect(mid, hi, 1, lo - hi + 1, BLACK);
                canvas.fill_rect(mid - 3, hi, 7, 1, BLACK);
                canvas.fill_rect(mid - 3, lo, 7, 1, BLACK);
                label_y = hi;
            }
            let label = format!("{:.0}", ma.mean);
            canvas.text(
                x + (bar_w.saturating_sub(label.len() * CHAR_WIDTH)) / 2,
                label_y.saturating_sub(CHAR_HEIGHT + 2),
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
    for (m, group) in groups.iter().enumerate() {
        let y = top + m * 14;
        canvas.fill_rect(legend_x, y, 10, 10, PALETTE[m % PALETTE.len()]);
        canvas.text(legend_x + 14, y + 2, group.name, BLACK, 1);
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
    let tables: Vec<_> = c.groups().iter().map(group_by_perturbation).collect();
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
                errors: None,
            })
            .collect();
        let report =
            Report { run: name.into(), method: name.into(), frames: 16, cases, attacked_by: None, best_possible: None };
        Row { name: name.into(), seed: None, report, epochs: 1, seconds_per_epoch: None, images_per_second: None }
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
