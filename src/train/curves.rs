//! `curves.png`: a run's losses per epoch (log scale) and, where the curriculum moved it, c,
//! drawn from `log.csv` after every epoch.

use crate::plot::{Canvas, Series, WHITE, line_chart};

/// The chart of a `log.csv` text: every `train_*` column and `validation_loss`, then c when it
/// is not 0 throughout. `None` for a log without rows.
pub fn render(log: &str) -> Option<Canvas> {
    let mut lines = log.lines();
    let header: Vec<&str> = lines.next()?.split(',').collect();
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap_or(f64::NAN)).collect())
        .filter(|r: &Vec<f64>| !r.is_empty())
        .collect();
    if rows.is_empty() {
        return None;
    }
    let column = |i: usize| rows.iter().map(|r| r.get(i).copied().unwrap_or(f64::NAN)).collect::<Vec<f64>>();
    let losses: Vec<Series> = header
        .iter()
        .enumerate()
        .filter(|(_, n)| n.starts_with("train_") || **n == "validation_loss")
        .map(|(i, n)| Series { name: n.replace("_loss", "").replace("train_", "train "), values: column(i) })
        .collect();
    let mut charts = vec![line_chart("losses per epoch", "epoch", &losses, true)];
    if let Some(i) = header.iter().position(|n| *n == "c") {
        let c = column(i);
        if c.iter().any(|&v| v != 0.0) {
            charts.push(line_chart(
                "curriculum c per epoch",
                "epoch",
                &[Series { name: "c".into(), values: c }],
                false,
            ));
        }
    }
    let width = charts.iter().map(|c| c.width).max().unwrap_or(1);
    let mut canvas = Canvas::new(width, charts.iter().map(|c| c.height).sum(), WHITE);
    let mut y = 0;
    for chart in &charts {
        canvas.blit(0, y, chart.width, chart.height, &chart.pixels);
        y += chart.height;
    }
    Some(canvas)
}

#[cfg(test)]
mod tests {
    /// A log's chart has both panels when c moved, one when it did not; an empty log none.
    #[test]
    fn curves_show_the_curriculum_only_where_it_moved() {
        let log = "epoch,train_reconstruction,train_regression,train_total,validation_loss,c,seconds,images_per_s,new_best\n\
                   0,0.04,10.9,10.95,5.87,0.00,128.9,13.9,true\n1,0.03,5.7,5.77,5.00,0.10,123.5,14.5,true\n";
        let both = super::render(log).unwrap();
        let flat = super::render(&log.replace("0.10,123", "0.00,123")).unwrap();
        assert!(both.height > flat.height && both.width == flat.width);
        // Something is drawn in colour (a series), not only black text on white.
        let coloured = both.pixels.chunks_exact(3).filter(|p| p[0] != p[1] || p[1] != p[2]).count();
        assert!(coloured > 100, "{coloured} coloured pixels");
        assert!(super::render("epoch,train_total,validation_loss,c\n").is_none());
    }
}
