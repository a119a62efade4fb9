//! Tracks: verified matches joined by union–find into sets of features that see
//! one 3D point. A match that would put two features of one image into a set is
//! refused, strongest pairs first, so that a few wrong matches cannot chain many
//! points into one inconsistent track.

/// Features of one 3D point: `(image, feature index)`, sorted by image.
pub type Track = Vec<(u32, u32)>;

/// The observations whose reprojection error (`error(image, feature)`, `None` where
/// it cannot be computed, e.g. behind the camera) is at most `max`.
pub(crate) fn observations_within(
    obs: &[(u32, u32)],
    max: f64,
    error: impl Fn(usize, usize) -> Option<f64>,
) -> Vec<(u32, u32)> {
    obs.iter()
        .copied()
        .filter(|&(i, f)| error(i as usize, f as usize).is_some_and(|e| e <= max))
        .collect()
}

/// Union–find whose sets never hold two features of one image: a union that would
/// create such a conflict is refused (the weaker match loses, since matches are
/// added strongest pair first).
struct UnionFind {
    parent: Vec<u32>,
    /// Sorted images of each root's set.
    images: Vec<Vec<u32>>,
}

impl UnionFind {
    fn new(image_of: &[u32]) -> Self {
        Self {
            parent: (0..image_of.len() as u32).collect(),
            images: image_of.iter().map(|&i| vec![i]).collect(),
        }
    }
    fn find(&mut self, mut x: u32) -> u32 {
        while self.parent[x as usize] != x {
            let p = self.parent[x as usize];
            self.parent[x as usize] = self.parent[p as usize];
            x = p;
        }
        x
    }
    /// Joins the sets of `a` and `b` unless they share an image; true when joined (or already one).
    fn union(&mut self, a: u32, b: u32) -> bool {
        let (a, b) = (self.find(a), self.find(b));
        if a == b {
            return true;
        }
        let (ia, ib) = (&self.images[a as usize], &self.images[b as usize]);
        let (mut x, mut y) = (0, 0);
        let mut merged = Vec::with_capacity(ia.len() + ib.len());
        while x < ia.len() || y < ib.len() {
            if y == ib.len() || (x < ia.len() && ia[x] < ib[y]) {
                merged.push(ia[x]);
                x += 1;
            } else if x == ia.len() || ib[y] < ia[x] {
                merged.push(ib[y]);
                y += 1;
            } else {
                return false; // both sets see this image: a conflict
            }
        }
        // Attach the smaller set under the larger.
        let (root, child) = if ia.len() >= ib.len() { (a, b) } else { (b, a) };
        self.parent[child as usize] = root;
        self.images[root as usize] = merged;
        self.images[child as usize] = Vec::new();
        true
    }
}

/// For each image, the first feature at the same position as each feature: SIFT
/// gives one feature per orientation at a location, and tracks must treat them as one
/// keypoint, or the matches of different orientations look like conflicts.
pub fn same_position_representatives(keypoints: &[Vec<nalgebra::Vector2<f64>>]) -> Vec<Vec<u32>> {
    keypoints
        .iter()
        .map(|kps| {
            let mut first: std::collections::HashMap<(u64, u64), u32> =
                std::collections::HashMap::with_capacity(kps.len());
            kps.iter()
                .enumerate()
                .map(|(f, p)| {
                    *first
                        .entry((p.x.to_bits(), p.y.to_bits()))
                        .or_insert(f as u32)
                })
                .collect()
        })
        .collect()
}

/// Builds tracks from the inlier matches of verified pairs `(image i, image j, matches)`,
/// with features mapped to their representatives (see [`same_position_representatives`]).
/// Returns tracks of at least two images, in a deterministic order.
pub fn build_tracks(
    representative: &[Vec<u32>],
    pairs: &[(usize, usize, Vec<[u32; 2]>)],
) -> Vec<Track> {
    let num_features: Vec<usize> = representative.iter().map(|r| r.len()).collect();
    let mut offset = vec![0u32; num_features.len() + 1];
    for (i, &n) in num_features.iter().enumerate() {
        offset[i + 1] = offset[i] + n as u32;
    }
    let total = offset[num_features.len()] as usize;
    let mut image_of = vec![0u32; total];
    for i in 0..num_features.len() {
        for g in offset[i]..offset[i + 1] {
            image_of[g as usize] = i as u32;
        }
    }
    let mut uf = UnionFind::new(&image_of);
    let mut used = vec![false; total];
    // Strongest pairs first, so that a conflict rejects the match of the weaker pair.
    let mut order: Vec<&(usize, usize, Vec<[u32; 2]>)> = pairs.iter().collect();
    order.sort_by(|a, b| b.2.len().cmp(&a.2.len()).then((a.0, a.1).cmp(&(b.0, b.1))));
    for (i, j, m) in order {
        for p in m {
            if (p[0] as usize) < num_features[*i] && (p[1] as usize) < num_features[*j] {
                let (a, b) = (
                    offset[*i] + representative[*i][p[0] as usize],
                    offset[*j] + representative[*j][p[1] as usize],
                );
                if uf.union(a, b) {
                    used[a as usize] = true;
                    used[b as usize] = true;
                }
            }
        }
    }
    let mut groups: std::collections::BTreeMap<u32, Vec<(u32, u32)>> =
        std::collections::BTreeMap::new();
    for g in 0..total as u32 {
        if used[g as usize] {
            let root = uf.find(g);
            let i = image_of[g as usize];
            groups
                .entry(root)
                .or_default()
                .push((i, g - offset[i as usize]));
        }
    }
    let mut tracks = Vec::with_capacity(groups.len());
    for (_, mut t) in groups {
        t.sort_unstable();
        debug_assert!(
            t.windows(2).all(|w| w[0].0 != w[1].0),
            "conflict-free by construction"
        );
        if t.len() >= 2 {
            tracks.push(t);
        }
    }
    tracks
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joins_and_splits() {
        // Image 0 feature 0 <-> image 1 feature 3 <-> image 2 feature 1; the conflicting
        // match of image 1 feature 4 with image 2 feature 1 is refused.
        let pairs = vec![
            (0, 1, vec![[0, 3], [1, 5]]),
            (1, 2, vec![[3, 1], [4, 1]]),
            (0, 2, vec![[2, 0]]),
        ];
        let reps: Vec<Vec<u32>> = [3u32, 6, 2].iter().map(|&n| (0..n).collect()).collect();
        let t = build_tracks(&reps, &pairs);
        assert!(t.contains(&vec![(0, 0), (1, 3), (2, 1)]), "{t:?}");
        assert!(t.contains(&vec![(0, 1), (1, 5)]));
        assert!(t.contains(&vec![(0, 2), (2, 0)]));
        assert_eq!(t.len(), 3);
        // Features 3 and 4 of image 1 at one position are one keypoint: no conflict.
        let kp = |n: usize| {
            (0..n)
                .map(|k| nalgebra::Vector2::new(k as f64, 0.0))
                .collect::<Vec<_>>()
        };
        let mut k1 = kp(6);
        k1[4] = k1[3];
        let reps = same_position_representatives(&[kp(3), k1, kp(2)]);
        assert_eq!(reps[1], vec![0, 1, 2, 3, 3, 5]);
        let t = build_tracks(&reps, &pairs);
        assert!(t.contains(&vec![(0, 0), (1, 3), (2, 1)]), "{t:?}");
    }
}
