//! End to end on synthetic "places": views of the same place share most local descriptors;
//! a model trained on the database must retrieve each query's place first, also after the
//! byte round trip and in every encoding.

use plumb_retrieval::{Encoding, KmeansOptions, Pca, PcaOptions, VladModel, encode_rows, kmeans, top_k};
use rand::{Rng, SeedableRng};

const DIM: usize = 32;

fn unit(rng: &mut impl Rng) -> Vec<f32> {
    let mut v: Vec<f32> = (0..DIM).map(|_| rng.random::<f32>() - 0.5).collect();
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    v.iter_mut().for_each(|x| *x /= n);
    v
}

/// One view of `place`: 60 % of its descriptors (jittered), 40 % clutter.
fn view(place: &[Vec<f32>], rng: &mut impl Rng) -> Vec<f32> {
    let mut out = Vec::new();
    for d in place {
        if rng.random::<f32>() < 0.6 {
            let mut x: Vec<f32> = d.iter().map(|v| v + 0.05 * (rng.random::<f32>() - 0.5)).collect();
            let n = x.iter().map(|x| x * x).sum::<f32>().sqrt();
            x.iter_mut().for_each(|v| *v /= n);
            out.extend(x);
        } else {
            out.extend(unit(rng));
        }
    }
    out
}

#[test]
fn places_are_retrieved_through_the_serialised_model() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let places: Vec<Vec<Vec<f32>>> = (0..30).map(|_| (0..80).map(|_| unit(&mut rng)).collect()).collect();
    let db_views: Vec<Vec<f32>> = places.iter().flat_map(|p| [view(p, &mut rng), view(p, &mut rng)]).collect();
    let all_local: Vec<f32> = db_views.concat();
    let vocab = kmeans::train(&all_local, DIM, &KmeansOptions { clusters: 16, iterations: 20, max_samples: 50_000, seed: 0 }).unwrap();
    let vlads: Vec<f32> = db_views.iter().flat_map(|v| plumb_retrieval::vlad::aggregate(&vocab, v).unwrap()).collect();
    let pca = Pca::fit(&vlads, 16 * DIM, &PcaOptions { dimension: 48, ..Default::default() }).unwrap();
    let model = VladModel { vocabulary: vocab, pca, whitened: true };
    let model = VladModel::from_bytes(&model.to_bytes()).unwrap();
    assert_eq!(model.output_dim(), 48);

    let db: Vec<f32> = db_views.iter().flat_map(|v| model.describe(v).unwrap()).collect();
    for enc in [Encoding::F32, Encoding::F16, Encoding::I8] {
        let bytes = encode_rows(&db, enc);
        let mut correct = 0;
        for (p, place) in places.iter().enumerate() {
            let q = model.describe(&view(place, &mut rng)).unwrap();
            let hit = top_k(&bytes, enc, &q, 1).unwrap()[0];
            correct += (hit.index / 2 == p) as usize;
        }
        assert!(correct >= 28, "{enc:?}: {correct} / 30 places retrieved first");
    }
}

#[test]
fn damaged_model_bytes_are_errors() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let local: Vec<f32> = (0..200).flat_map(|_| unit(&mut rng)).collect();
    let vocab = kmeans::train(&local, DIM, &KmeansOptions { clusters: 4, ..Default::default() }).unwrap();
    let vlads: Vec<f32> = local.chunks(10 * DIM).flat_map(|v| plumb_retrieval::vlad::aggregate(&vocab, v).unwrap()).collect();
    let pca = Pca::fit(&vlads, 4 * DIM, &PcaOptions { dimension: 8, ..Default::default() }).unwrap();
    let bytes = VladModel { vocabulary: vocab, pca, whitened: true }.to_bytes();
    assert!(VladModel::from_bytes(&bytes[..bytes.len() - 4]).is_err());
    assert!(VladModel::from_bytes(&bytes[..10]).is_err());
    let mut wrong = bytes.clone();
    wrong[0] = b'X';
    assert!(VladModel::from_bytes(&wrong).is_err());
    let mut huge = bytes.clone();
    huge[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(VladModel::from_bytes(&huge).is_err());
    let mut nan = bytes;
    let at = nan.len() - 4;
    nan[at..].copy_from_slice(&f32::NAN.to_le_bytes());
    assert!(VladModel::from_bytes(&nan).is_err());
}
