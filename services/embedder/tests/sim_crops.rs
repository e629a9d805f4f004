//! The embedder with the bundled re-id model on simulated four-drone steps: one unit-length
//! embedding per detection, the same person closer to themself a second later than to the
//! others, and a cap that counts what it leaves out.

mod common;

use embedder::Embedder;

#[test]
fn every_detection_gets_a_unit_embedding_and_the_same_person_is_nearest() {
    let mut e = Embedder::open(&common::config(256), common::env()).expect("bundled re-id model");
    let mut sim = common::simulator(6);
    let a = common::render(&mut sim, 30);
    let b = common::render(&mut sim, 30);
    assert!(a.boxes() >= 8, "only {} boxes in view", a.boxes());
    let (ea, ra) = e.embed_step(&a.frames()).expect("step a");
    let (eb, _) = e.embed_step(&b.frames()).expect("step b");
    assert_eq!(ra.crops, a.boxes());
    assert_eq!(ra.left_out, 0);
    for (f, dets) in ea.iter().zip(&a.detections) {
        assert_eq!(f.embeddings.len(), dets.len());
        for v in &f.embeddings {
            let v = v.expect("an embedding for every detection");
            let n: f32 = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            assert!((n - 1.0).abs() < 1e-4, "norm {n}");
        }
    }
    // For each person in a drone's view at step a and again a second later (step b, same
    // drone): are they nearer to themself than to everyone else of step b?
    let (mut queries, mut hits, mut same, mut diff) = (0, 0, Vec::new(), Vec::new());
    for d in 0..a.frames.len() {
        for (i, actor) in a.actors[d].iter().enumerate() {
            let Some(j) = b.actors[d].iter().position(|x| x == actor) else {
                continue;
            };
            let q = ea[d].embeddings[i].expect("query");
            let dot = |v: &[f32; 128]| q.iter().zip(v).map(|(x, y)| x * y).sum::<f32>();
            let sims: Vec<f32> = eb[d]
                .embeddings
                .iter()
                .map(|v| dot(&v.expect("g")))
                .collect();
            if sims.len() < 2 {
                continue;
            }
            queries += 1;
            let best = (0..sims.len()).max_by(|&x, &y| sims[x].total_cmp(&sims[y]));
            hits += usize::from(best == Some(j));
            same.push(sims[j]);
            diff.extend(
                sims.iter()
                    .enumerate()
                    .filter(|(k, _)| *k != j)
                    .map(|(_, s)| *s),
            );
        }
    }
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    assert!(queries >= 6, "only {queries} people seen twice");
    assert!(
        mean(&same) > mean(&diff) + 0.1,
        "same person {:.3}, others {:.3}",
        mean(&same),
        mean(&diff)
    );
    assert!(
        hits * 10 >= queries * 7,
        "nearest is the same person in {hits} of {queries}"
    );
}

#[test]
fn the_cap_embeds_that_many_crops_and_counts_the_rest_per_frame() {
    let mut e = Embedder::open(&common::config(5), common::env()).expect("bundled re-id model");
    let mut sim = common::simulator(30);
    let s = common::render(&mut sim, 30);
    let total = s.boxes();
    assert!(total > 5, "{total} boxes");
    let (out, r) = e.embed_step(&s.frames()).expect("step");
    assert_eq!(r.crops, 5);
    assert_eq!(r.left_out, total - 5);
    let mut present = 0;
    for (f, dets) in out.iter().zip(&s.detections) {
        let p = f.embeddings.iter().filter(|v| v.is_some()).count();
        assert_eq!(p + f.left_out as usize, dets.len());
        present += p;
    }
    assert_eq!(present, 5);
    // In turns across the drones: each drone with a box gets its first one embedded.
    for (f, dets) in out.iter().zip(&s.detections) {
        if !dets.is_empty() {
            assert!(f.embeddings[0].is_some());
        }
    }
    // Into the message: a zero entry for each left-out detection, and the count.
    let mut m = ipc_types::Embeddings::default();
    let d = s
        .detections
        .iter()
        .position(|d| d.len() >= 2)
        .expect("a drone with 2 boxes");
    embedder::fill_embeddings(
        Default::default(),
        Default::default(),
        s.detections[d].len(),
        &out[d],
        &r,
        1,
        &mut m,
    );
    assert_eq!(m.detections as usize, s.detections[d].len());
    let present = m.embeddings.iter().filter(|v| v.is_present()).count();
    assert_eq!(present + m.left_out as usize, m.detections as usize);
}
