//! Frames without labels, as `predict` takes them: image files named one by one, every image in
//! a folder, or the paths of a list file (one a line, relative to the list).

use std::path::{Path, PathBuf};

use super::index::{self, Entry, Listing};
use super::{Dataset, LoadOptions, LoadReport};
use crate::error::{Error, Result};

/// The file endings taken as images in a folder.
pub const IMAGE_EXTENSIONS: [&str; 3] = ["jpg", "jpeg", "png"];

/// Every image in `dir` (by [`IMAGE_EXTENSIONS`], not descending into folders), in name order.
pub fn in_folder(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut images: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
        })
        .collect();
    images.sort();
    if images.is_empty() {
        return Err(Error::data(dir, None, format!("{} holds no .jpg, .jpeg or .png image", dir.display())));
    }
    Ok(images)
}

/// Load `paths`' frames (skipping bad ones and cutting each as `options` say), each entry named
/// by the image itself.
pub fn load_files(paths: &[PathBuf], options: &LoadOptions) -> Result<(Dataset, LoadReport)> {
    let entries = paths.iter().map(|p| Entry {
        file: p.clone(),
        line: 0,
        image: p.clone(),
        label: 0.0,
        role: None,
        view: None,
        throttle: None,
        speed: None,
    });
    index::load(Listing { entries: entries.collect(), problems: Vec::new() }, options.skip_bad, options.crop)
}

/// Load the frames a list file names, one path a line (relative to the list's folder; blank
/// lines aside), each entry named by its line; `options` as for [`load_files`].
pub fn load_list(list: &Path, options: &LoadOptions) -> Result<(Dataset, LoadReport)> {
    let text = index::read_text(list)?;
    let dir = list.parent().unwrap_or(Path::new("."));
    let mut listing = Listing::default();
    for (i, line) in text.lines().enumerate() {
        let name = line.trim();
        if !name.is_empty() {
            let entry = Entry {
                file: list.to_path_buf(),
                line: i + 1,
                image: dir.join(name),
                label: 0.0,
                role: None,
                view: None,
                throttle: None,
                speed: None,
            };
            listing.entries.push(entry);
        }
    }
    index::load(listing, options.skip_bad, options.crop)
}
