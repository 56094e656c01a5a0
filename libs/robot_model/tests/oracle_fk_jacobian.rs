//! FK and Jacobian against Pinocchio 4.1.0 reference values for every robot in
//! `shared/data/robots/FK_JACOBIAN_ORACLE_pinocchio.json` (6 configurations each).

mod common;

use robot_model::Robot;

const TOL: f64 = 1e-6;

#[test]
fn fk_and_jacobian_match_pinocchio_for_every_oracle_robot() {
    let oracle = common::read_json("FK_JACOBIAN_ORACLE_pinocchio.json");
    let robots = oracle["robots"].as_object().expect("robots object");
    assert!(robots.len() >= 6, "oracle lists {} robots", robots.len());
    let packages = common::package_paths();
    let mut checked_cases = 0;
    for (name, entry) in robots {
        let urdf = common::robots_dir().join(entry["urdf"].as_str().expect("urdf path"));
        let robot =
            Robot::from_urdf_file(&urdf, &packages).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(
            robot.root_link(),
            entry["root_link"].as_str().unwrap(),
            "{name}: root link"
        );
        let names: Vec<&str> = entry["joint_names"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        assert_eq!(robot.joint_names(), names, "{name}: joint order");
        assert_eq!(
            robot.dof() as u64,
            entry["nv"].as_u64().unwrap(),
            "{name}: dof"
        );
        let ee = entry["ee_frame"].as_str().unwrap();
        let cases = entry["cases"].as_array().unwrap();
        assert_eq!(cases.len(), 6, "{name}: case count");
        for (ci, case) in cases.iter().enumerate() {
            let q = common::f64s(&case["q"]);
            let pose = robot.link_pose(&q, ee).unwrap().to_homogeneous();
            let t = case["T_root_ee"].as_array().unwrap();
            for r in 0..4 {
                let row = common::f64s(&t[r]);
                for c in 0..4 {
                    let d = (pose[(r, c)] - row[c]).abs();
                    assert!(
                        d <= TOL,
                        "{name} case {ci}: T[{r}][{c}] = {} vs pinocchio {} (q = {q:?})",
                        pose[(r, c)],
                        row[c]
                    );
                }
            }
            let j = robot.jacobian(&q, ee).unwrap();
            let jr = case["jacobian"].as_array().unwrap();
            assert_eq!(jr.len(), 6);
            for r in 0..6 {
                let row = common::f64s(&jr[r]);
                assert_eq!(row.len(), robot.dof(), "{name}: jacobian width");
                for c in 0..row.len() {
                    let d = (j[(r, c)] - row[c]).abs();
                    assert!(
                        d <= TOL,
                        "{name} case {ci}: J[{r}][{c}] = {} vs pinocchio {}",
                        j[(r, c)],
                        row[c]
                    );
                }
            }
            checked_cases += 1;
        }
    }
    assert_eq!(checked_cases, 6 * robots.len());
}
