//! Clean-up of a disparity map in levels: small speckles removed, holes filled from what
//! surrounds them (background for occlusions), a 3x3 median.

/// Marks as invalid the 4-connected regions (longitude wrapping) of valid pixels whose
/// neighbouring values differ by at most `max_diff` that have fewer than `min_size` pixels:
/// isolated blobs are what wrong matches look like.
pub fn remove_speckles(
    disp: &[f32],
    valid: &mut [bool],
    h: usize,
    w: usize,
    max_diff: f32,
    min_size: usize,
) {
    let mut label = vec![u32::MAX; h * w];
    let mut stack = Vec::new();
    let mut members = Vec::new();
    let mut next = 0u32;
    for seed in 0..h * w {
        if !valid[seed] || label[seed] != u32::MAX {
            continue;
        }
        label[seed] = next;
        stack.push(seed);
        members.clear();
        while let Some(i) = stack.pop() {
            members.push(i);
            let (r, c) = (i / w, i % w);
            let mut neighbours = [usize::MAX; 4];
            neighbours[0] = r * w + (c + 1) % w;
            neighbours[1] = r * w + (c + w - 1) % w;
            if r > 0 {
                neighbours[2] = i - w;
            }
            if r + 1 < h {
                neighbours[3] = i + w;
            }
            for j in neighbours {
                if j != usize::MAX
                    && valid[j]
                    && label[j] == u32::MAX
                    && (disp[j] - disp[i]).abs() <= max_diff
                {
                    label[j] = next;
                    stack.push(j);
                }
            }
        }
        if members.len() < min_size {
            for &i in &members {
                valid[i] = false;
            }
        }
        next += 1;
    }
}

/// What the checks made of a top pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    Valid,
    /// The bottom view matches its pixel to something nearer: the point is hidden from the
    /// bottom camera, and what fills it is background.
    Occluded,
    /// Inconsistent otherwise, or a speckle: a wrong match.
    Mismatched,
}

/// Fills each pixel that is not [`Status::Valid`] from the first valid pixel in each of 8
/// directions (longitude wrapping, at most `reach` steps): occluded pixels take the second
/// smallest of those disparities (the background, robust to one stray value), mismatched ones
/// the median (Hirschmüller 2008's interpolation). A pixel that sees no valid one keeps its value.
pub fn fill_directional(disp: &mut [f32], status: &[Status], h: usize, w: usize, reach: usize) {
    let source = disp.to_vec();
    const DIRS: [(isize, isize); 8] = [
        (0, 1),
        (0, -1),
        (1, 0),
        (-1, 0),
        (1, 1),
        (1, -1),
        (-1, 1),
        (-1, -1),
    ];
    let mut found = Vec::with_capacity(8);
    for r in 0..h {
        for c in 0..w {
            let i = r * w + c;
            if status[i] == Status::Valid {
                continue;
            }
            found.clear();
            for (dr, dc) in DIRS {
                let (mut rr, mut cc) = (r as isize, c as isize);
                for _ in 0..reach {
                    rr += dr;
                    cc = (cc + dc).rem_euclid(w as isize);
                    if rr < 0 || rr >= h as isize {
                        break;
                    }
                    let j = rr as usize * w + cc as usize;
                    if status[j] == Status::Valid {
                        found.push(source[j]);
                        break;
                    }
                }
            }
            if found.is_empty() {
                continue;
            }
            found.sort_unstable_by(|a, b| a.total_cmp(b));
            disp[i] = match status[i] {
                Status::Occluded => found[1.min(found.len() - 1)],
                _ => found[found.len() / 2],
            };
        }
    }
}

/// 3x3 median, longitude wrapping, rows clamped at the poles.
pub fn median3(disp: &[f32], h: usize, w: usize) -> Vec<f32> {
    let mut out = vec![0f32; h * w];
    for r in 0..h {
        let rows = [r.saturating_sub(1), r, (r + 1).min(h - 1)];
        for c in 0..w {
            let cols = [(c + w - 1) % w, c, (c + 1) % w];
            let mut v = [0f32; 9];
            for (i, &rr) in rows.iter().enumerate() {
                for (j, &cc) in cols.iter().enumerate() {
                    v[i * 3 + j] = disp[rr * w + cc];
                }
            }
            v.sort_unstable_by(|a, b| a.total_cmp(b));
            out[r * w + c] = v[4];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_small_blob_goes_and_its_hole_is_filled_from_the_background() {
        let (h, w) = (8, 6);
        let mut d = vec![2.0f32; h * w];
        // A far wall (2) in the top half, a near floor (9) below; a speckle of 30 inside.
        for r in 4..h {
            for c in 0..w {
                d[r * w + c] = 9.0;
            }
        }
        d[2 * w + 3] = 30.0;
        let mut valid = vec![true; h * w];
        remove_speckles(&d, &mut valid, h, w, 1.0, 3);
        assert!(!valid[2 * w + 3]);
        assert_eq!(valid.iter().filter(|v| !**v).count(), 1);
        // An occlusion hole across the edge takes the far side's value, the speckle its
        // surroundings'.
        let mut status: Vec<Status> = valid
            .iter()
            .map(|&v| if v { Status::Valid } else { Status::Mismatched })
            .collect();
        status[3 * w + 1] = Status::Occluded;
        status[4 * w + 1] = Status::Occluded;
        fill_directional(&mut d, &status, h, w, h);
        assert_eq!(d[2 * w + 3], 2.0);
        assert_eq!((d[3 * w + 1], d[4 * w + 1]), (2.0, 2.0));
        // Mismatched instead, the lower pixel takes the median of what it sees: the floor.
        let mut d2 = d.clone();
        d2[4 * w + 1] = 30.0;
        status[3 * w + 1] = Status::Mismatched;
        status[4 * w + 1] = Status::Mismatched;
        fill_directional(&mut d2, &status, h, w, h);
        assert_eq!(d2[4 * w + 1], 9.0);
    }

    #[test]
    fn regions_connect_across_the_seam() {
        let (h, w) = (3, 8);
        let mut d = vec![1.0f32; h * w];
        for r in 0..h {
            d[r * w] = 5.0;
            d[r * w + w - 1] = 5.0;
        }
        let mut valid = vec![true; h * w];
        remove_speckles(&d, &mut valid, h, w, 0.5, 6);
        // Column 0 and column 7 form one region of 6 across the seam: kept.
        assert!(valid.iter().all(|v| *v));
        remove_speckles(&d, &mut valid, h, w, 0.5, 7);
        assert!(!valid[0] && !valid[w - 1] && valid[1]);
    }
}
