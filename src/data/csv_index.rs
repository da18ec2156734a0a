//! A CSV index: `path,angle` per frame (the angle in steering-wheel degrees, paths relative to
//! the index), with an optional header. A first line is the header only when its fields are
//! the format's column names: `path` and `angle`, and optionally `split` (each frame's split:
//! train, val or test) and `throttle` (the throttle recorded with it), in any order, each once.
//! Every other line is a frame.

use std::path::Path;

use super::index::{self, Entry, Listing, Role};
use super::{Format, LoadOptions, STEERING_RATIO};
use crate::error::Result;

/// The column names a header may hold.
pub const COLUMNS: [&str; 4] = ["path", "angle", "split", "throttle"];

pub struct CsvIndex;

impl Format for CsvIndex {
    fn name(&self) -> &'static str {
        "CSV index"
    }

    /// A `.csv` file that is not another format's index (a Udacity log).
    fn detects(&self, path: &Path) -> bool {
        let named = |name: &str| path.file_name().is_some_and(|n| n == name);
        path.is_file() && path.extension().is_some_and(|e| e.eq_ignore_ascii_case("csv")) && !named(super::udacity::LOG)
    }

    fn check(&self, path: &Path) -> Result<()> {
        index::readable(path)
    }

    fn unit(&self, _: &LoadOptions) -> String {
        format!("steering-wheel degrees (the angle column), divided by {STEERING_RATIO}")
    }

    fn list(&self, path: &Path, _: &LoadOptions) -> Result<Listing> {
        let dir = path.parent().unwrap_or(Path::new("."));
        Ok(parse(&index::read_text(path)?, path, dir))
    }

    fn key(&self) -> &'static str {
        "csv"
    }
}

/// Where each column is, from a header or (without one) `path,angle`, the path being all
/// before the last comma.
#[derive(Clone, Copy, Debug)]
enum Columns {
    PathThenAngle,
    Named { path: usize, angle: usize, split: Option<usize>, throttle: Option<usize>, count: usize },
}

impl Columns {
    /// The columns of a header line; `None` where the line is not one (a frame); an error where
    /// it names only the format's columns but not as a header can (a column missing or twice).
    fn of_header(line: &str) -> Option<std::result::Result<Columns, String>> {
        let names: Vec<String> = line.split(',').map(|n| unquote(n).to_ascii_lowercase()).collect();
        if !names.iter().all(|n| COLUMNS.contains(&n.as_str())) {
            return None;
        }
        let at = |name: &str| names.iter().position(|n| n == name);
        let twice = COLUMNS.iter().find(|c| names.iter().filter(|n| n == c).count() > 1);
        Some(match (at("path"), at("angle"), twice) {
            // `path,angle`: the path is still all before the last comma.
            (Some(0), Some(1), None) if names.len() == 2 => Ok(Columns::PathThenAngle),
            (Some(path), Some(angle), None) => {
                Ok(Columns::Named { path, angle, split: at("split"), throttle: at("throttle"), count: names.len() })
            }
            (_, _, Some(c)) => Err(format!("the header names `{c}` twice")),
            _ => Err("a header names both `path` and `angle`".into()),
        })
    }

    fn parse(self, line: &str, file: &Path, number: usize, dir: &Path) -> std::result::Result<Entry, String> {
        let (name, angle, split, throttle) = match self {
            Columns::PathThenAngle => {
                let (path, angle) = line.rsplit_once(',').ok_or("expected `path,angle`")?;
                (path, angle, None, None)
            }
            Columns::Named { path, angle, split, throttle, count } => {
                let fields: Vec<&str> = line.split(',').collect();
                if fields.len() != count {
                    return Err(format!("{} fields, the header has {count}", fields.len()));
                }
                (fields[path], fields[angle], split.map(|s| fields[s]), throttle.map(|t| fields[t]))
            }
        };
        let name = unquote(name);
        if name.is_empty() {
            return Err("no image path".into());
        }
        let role = split.map(|s| Role::parse(&unquote(s))).transpose()?;
        let throttle = throttle.map(|t| index::number("throttle", &unquote(t))).transpose()?;
        Ok(Entry {
            file: file.to_path_buf(),
            line: number,
            image: dir.join(&name),
            label: index::number("angle", &unquote(angle))? / STEERING_RATIO,
            role,
            view: None,
            throttle,
            speed: None,
        })
    }
}

/// A field without the spaces around it and, where it is quoted as spreadsheets and pandas
/// quote (`"0.jpg"`), without its quotes (a doubled quote inside standing for one).
fn unquote(field: &str) -> String {
    let field = field.trim();
    match field.strip_prefix('"').and_then(|f| f.strip_suffix('"')) {
        Some(inner) => inner.replace("\"\"", "\""),
        None => field.to_string(),
    }
}

/// The entries of an index's text (its images relative to `dir`) and each bad line.
pub fn parse(text: &str, file: &Path, dir: &Path) -> Listing {
    let mut listing = Listing::default();
    let mut columns = Columns::PathThenAngle;
    for (i, line) in text.lines().enumerate() {
        if i == 0 {
            match Columns::of_header(line) {
                Some(Ok(header)) => {
                    columns = header;
                    continue;
                }
                Some(Err(what)) => {
                    listing.push(file, 1, Err(what));
                    return listing;
                }
                None => {}
            }
        }
        let line = line.trim();
        let parsed = if line.is_empty() { Ok(None) } else { columns.parse(line, file, i + 1, dir).map(Some) };
        listing.push(file, i + 1, parsed);
    }
    listing
}
