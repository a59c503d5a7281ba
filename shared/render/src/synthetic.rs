//! Generated scenes for tests and benchmarks: random Gaussian clouds with full SH.

use plumb_gaussians::{Gaussian, Gaussians, logit};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `n` Gaussians in the box `[-extent, extent]² x [z0, z1]`, random orientations, scales
/// log-uniform in `[s_min, s_max]`, opacities in [0.2, 0.99], SH degree `degree`.
pub fn random_cloud(n: usize, seed: u64, extent: f32, z: (f32, f32), scale: (f32, f32), degree: u8) -> Gaussians {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut g = Gaussians::new(degree).expect("degree <= 3");
    let k = g.coeffs();
    let (ls0, ls1) = (scale.0.ln(), scale.1.ln());
    for _ in 0..n {
        let q: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0f32..1.0));
        let qn = q.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-3);
        let sh: Vec<[f32; 3]> =
            (0..k).map(|j| std::array::from_fn(|_| if j == 0 { rng.random_range(-1.5f32..1.5) } else { rng.random_range(-0.3f32..0.3) })).collect();
        g.push(
            Gaussian {
                position: [rng.random_range(-extent..extent), rng.random_range(-extent..extent), rng.random_range(z.0..z.1)],
                rotation: q.map(|v| v / qn),
                log_scale: std::array::from_fn(|_| rng.random_range(ls0..ls1)),
                opacity_logit: logit(rng.random_range(0.2f32..0.99)),
            },
            &sh,
        );
    }
    g
}
