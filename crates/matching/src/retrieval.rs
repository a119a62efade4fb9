//! Image retrieval for pair selection: which image pairs are worth matching when
//! matching all of them would cost too much. A visual vocabulary is learned from
//! the images' own descriptors (spherical k-means), every image becomes a tf-idf
//! weighted bag of visual words, and each image is paired with the images whose
//! vectors are most similar (Sivic & Zisserman, "Video Google", ICCV 2003; the
//! square root of the term frequencies against burstiness, Jégou et al. 2009).
//! Nearest words are found by the same exact search as descriptor matching.

use crate::descriptor::{match_descriptors, MatchOptions};
use parallax_features::{Features, DESCRIPTOR_SIZE};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rayon::prelude::*;

/// Options of [`Vocabulary::train`] and [`RetrievalIndex::pairs`].
#[derive(Clone, Debug)]
pub struct RetrievalOptions {
    /// Visual words. Default 2048.
    pub words: usize,
    /// Descriptors (over all images) the vocabulary is learned from. Default 65536
    /// (32 per word).
    pub training_descriptors: usize,
    /// k-means iterations. Default 8.
    pub iterations: usize,
    /// Most similar images each image is paired with. Default 30.
    pub neighbours: usize,
    /// Seed of the initial words. Default 0.
    pub seed: u64,
}

impl Default for RetrievalOptions {
    fn default() -> Self {
        Self {
            words: 2048,
            training_descriptors: 65536,
            iterations: 8,
            neighbours: 30,
            seed: 0,
        }
    }
}

impl RetrievalOptions {
    /// How many descriptors of each of `images` images go into the training set.
    pub fn samples_per_image(&self, images: usize) -> usize {
        self.training_descriptors.div_ceil(images.max(1)).max(1)
    }
}

/// `count` descriptors of `f` spread evenly over its list (all where it has fewer).
pub fn sample_descriptors(f: &Features, count: usize) -> Vec<u8> {
    let n = f.len();
    if n <= count {
        return f.descriptors.clone();
    }
    let mut out = Vec::with_capacity(count * DESCRIPTOR_SIZE);
    for k in 0..count {
        out.extend_from_slice(f.descriptor(k * n / count));
    }
    out
}

/// The nearest of `words` (by cosine similarity) of every descriptor of `f`.
fn nearest_words(f: &Features, words: &Features) -> Vec<u32> {
    let opt = MatchOptions {
        candidates: 2,
        mutual: false,
        ..Default::default()
    };
    let (_, cands) = match_descriptors(f, words, &opt);
    cands.lists.iter().map(|l| l[0].0).collect()
}

/// A visual vocabulary: 8-bit unit-direction centroids of descriptor clusters.
#[derive(Clone, Debug)]
pub struct Vocabulary {
    words: Features,
}

impl Vocabulary {
    /// Spherical k-means (cosine similarity, as descriptor matching uses) on
    /// `descriptors` (rows of [`DESCRIPTOR_SIZE`] bytes), started from distinct
    /// samples drawn with `opt.seed`. Deterministic at any thread count. Fewer
    /// samples than words give one word per sample.
    pub fn train(descriptors: Vec<u8>, opt: &RetrievalOptions) -> Self {
        let samples = Features::from_descriptors(descriptors);
        let n = samples.len();
        if n == 0 {
            return Self {
                words: Features::default(),
            };
        }
        let mut order: Vec<usize> = (0..n).collect();
        order.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(opt.seed));
        let k = opt.words.clamp(1, n);
        let mut words = Features::from_descriptors(
            order[..k]
                .iter()
                .flat_map(|&i| samples.descriptor(i).iter().copied())
                .collect(),
        );
        // Unit-length samples, summed per word in sample order (deterministic).
        let unit = crate::descriptor::to_unit_f32(&samples);
        for _ in 0..opt.iterations {
            let assigned = nearest_words(&samples, &words);
            let mut sums = vec![[0f32; DESCRIPTOR_SIZE]; k];
            let mut counts = vec![0usize; k];
            for (u, &w) in unit.chunks_exact(DESCRIPTOR_SIZE).zip(&assigned) {
                if w == u32::MAX {
                    continue;
                }
                counts[w as usize] += 1;
                for (s, v) in sums[w as usize].iter_mut().zip(u) {
                    *s += v;
                }
            }
            for (w, (s, &c)) in sums.iter().zip(&counts).enumerate() {
                // A word nothing chose keeps its direction.
                if c == 0 {
                    continue;
                }
                // Cosine similarity ignores length: scale the mean direction to use
                // the full byte range.
                let max = s.iter().fold(0f32, |a, &b| a.max(b));
                if max <= 0.0 {
                    continue;
                }
                let row = &mut words.descriptors[w * DESCRIPTOR_SIZE..(w + 1) * DESCRIPTOR_SIZE];
                for (o, &v) in row.iter_mut().zip(s) {
                    *o = (v / max * 255.0).round() as u8;
                }
            }
        }
        Self { words }
    }

    /// Number of words.
    pub fn len(&self) -> usize {
        self.words.len()
    }

    pub fn is_empty(&self) -> bool {
        self.words.is_empty()
    }

    /// How often each word is the nearest of one of `f`'s descriptors.
    pub fn histogram(&self, f: &Features) -> Vec<u32> {
        let mut h = vec![0u32; self.len()];
        if f.is_empty() || self.is_empty() {
            return h;
        }
        for w in nearest_words(f, &self.words) {
            if let Some(c) = h.get_mut(w as usize) {
                *c += 1;
            }
        }
        h
    }
}

/// Bag-of-words vectors of a set of images, tf-idf weighted and normalised.
#[derive(Clone, Debug)]
pub struct RetrievalIndex {
    /// Unit vectors, one row of `words` values per image.
    vectors: Vec<Vec<f32>>,
}

impl RetrievalIndex {
    /// The index of images given by their word histograms (all of one vocabulary).
    /// A word's weight is `ln(N / n_w)` (`n_w`: images that hold it), applied to the
    /// square root of its count in an image.
    pub fn new(histograms: &[Vec<u32>]) -> Self {
        let n = histograms.len();
        let words = histograms.first().map_or(0, Vec::len);
        let mut holding = vec![0usize; words];
        for h in histograms {
            for (c, &v) in holding.iter_mut().zip(h) {
                *c += (v > 0) as usize;
            }
        }
        let idf: Vec<f32> = holding
            .iter()
            .map(|&c| {
                if c == 0 {
                    0.0
                } else {
                    (n as f32 / c as f32).ln()
                }
            })
            .collect();
        let vectors = histograms
            .iter()
            .map(|h| {
                let mut v: Vec<f32> = h
                    .iter()
                    .zip(&idf)
                    .map(|(&c, &w)| (c as f32).sqrt() * w)
                    .collect();
                let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
                if norm > 0.0 {
                    for x in &mut v {
                        *x /= norm;
                    }
                }
                v
            })
            .collect();
        Self { vectors }
    }

    /// Cosine similarity of the vectors of images `i` and `j` (0 to 1).
    pub fn similarity(&self, i: usize, j: usize) -> f32 {
        self.vectors[i]
            .iter()
            .zip(&self.vectors[j])
            .map(|(a, b)| a * b)
            .sum()
    }

    /// Each image with its `neighbours` most similar images (ties to the lower
    /// index), as pairs `(i, j)` with `i < j`, sorted and without repeats.
    pub fn pairs(&self, neighbours: usize) -> Vec<(usize, usize)> {
        let n = self.vectors.len();
        let mut out: Vec<(usize, usize)> = (0..n)
            .into_par_iter()
            .flat_map_iter(|i| {
                let mut sims: Vec<(f32, usize)> = (0..n)
                    .filter(|&j| j != i)
                    .map(|j| (self.similarity(i, j), j))
                    .collect();
                sims.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
                sims.truncate(neighbours);
                sims.into_iter().map(move |(_, j)| (i.min(j), i.max(j)))
            })
            .collect();
        out.sort_unstable();
        out.dedup();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    /// Descriptors of "scene" `s`: random patterns of that scene, with noise.
    fn image(rng: &mut impl Rng, pool: &[[u8; DESCRIPTOR_SIZE]], count: usize) -> Features {
        let mut d = Vec::new();
        for _ in 0..count {
            let p = &pool[rng.random_range(0..pool.len())];
            for &v in p {
                d.push((v as i32 + rng.random_range(-12..=12)).clamp(0, 255) as u8);
            }
        }
        Features::from_descriptors(d)
    }

    #[test]
    fn images_of_one_scene_retrieve_each_other() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        // Three scenes of 300 distinct patterns each, 6 images per scene.
        let pools: Vec<Vec<[u8; DESCRIPTOR_SIZE]>> = (0..3)
            .map(|_| {
                (0..300)
                    .map(|_| std::array::from_fn(|_| rng.random_range(0..=255u32) as u8))
                    .collect()
            })
            .collect();
        let images: Vec<(usize, Features)> = (0..18)
            .map(|i| (i % 3, image(&mut rng, &pools[i % 3], 400)))
            .collect();
        let opt = RetrievalOptions {
            words: 256,
            training_descriptors: 4096,
            neighbours: 5,
            ..Default::default()
        };
        let per = opt.samples_per_image(images.len());
        let training: Vec<u8> = images
            .iter()
            .flat_map(|(_, f)| sample_descriptors(f, per))
            .collect();
        let vocab = Vocabulary::train(training.clone(), &opt);
        assert_eq!(vocab.len(), 256);
        let index = RetrievalIndex::new(
            &images
                .iter()
                .map(|(_, f)| vocab.histogram(f))
                .collect::<Vec<_>>(),
        );
        let pairs = index.pairs(opt.neighbours);
        // Every image's five neighbours are the other five images of its scene.
        assert_eq!(pairs.len(), 3 * 15, "{pairs:?}");
        for &(i, j) in &pairs {
            assert_eq!(images[i].0, images[j].0, "{i}-{j}");
        }
        let same = index.similarity(0, 3);
        let other = index.similarity(0, 1);
        assert!(same > 2.0 * other, "{same} vs {other}");
        // Deterministic.
        let again = Vocabulary::train(training, &opt);
        assert_eq!(again.words.descriptors, vocab.words.descriptors);
    }

    #[test]
    fn degenerate_inputs() {
        let opt = RetrievalOptions {
            words: 8,
            ..Default::default()
        };
        // Fewer samples than words: one word per sample.
        let d: Vec<u8> = (0..3 * DESCRIPTOR_SIZE).map(|k| (k % 251) as u8).collect();
        let v = Vocabulary::train(d, &opt);
        assert_eq!(v.len(), 3);
        let empty = Features::from_descriptors(vec![]);
        assert_eq!(v.histogram(&empty), vec![0, 0, 0]);
        let index = RetrievalIndex::new(&[vec![0, 0, 0], vec![1, 0, 0]]);
        assert_eq!(index.similarity(0, 1), 0.0);
        assert_eq!(index.pairs(3), vec![(0, 1)]);
        assert!(RetrievalIndex::new(&[]).pairs(3).is_empty());
    }
}
