// Exports for the models after CroCo and the Python reader, loaded the way their consumers load
// them (numpy, pandas, torch from Debian's /usr/bin/python3): DUSt3R's precomputed pairs for
// MegaDepth (the real Sacre-Coeur photos) and ARKitScenes (rendered rooms), the covisibility graph
// with N-view tuples, and xvc_catalogue.py's tables, visible sets and crop Dataset.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>

#include "geometry/file_util.h"
#include "stages/catalogue/catalogue.h"
#include "stages/exports/pair_exports.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"

namespace xvc {
namespace {
namespace fs = std::filesystem;
using test::RunStage;

// Runs a Python script (its text) with arguments; returns exit code and output.
test::CommandResult RunPython(const test::TempDir& dir, const std::string& name,
                              const std::string& script, const std::vector<std::string>& args) {
  test::WriteText(dir.File(name), script);
  std::string command =
      "PYTHONPATH='" + test::SourceDir() + "/scripts' /usr/bin/python3 '" + dir.File(name) + "'";
  for (const std::string& a : args) command += " '" + a + "'";
  return test::RunCommand(command + " 2>&1");
}

struct SelectedPairs {
  int count = 0;
  double score_sum = 0;
};
SelectedPairs Selected(Catalogue* catalogue, bool selected_only = true) {
  SelectedPairs result;
  for (const SceneRecord& scene : catalogue->Scenes())
    for (const PairRecord& p : catalogue->Pairs(scene.scene_id))
      if (p.selected || !selected_only) {
        ++result.count;
        result.score_sum += p.score;
      }
  return result;
}

// DUSt3R's MegaDepth preprocessing iterates `for scene, im1, im2, score in pairs`, splits
// scenes[scene] into (scene, sub-model), reads <root>/<scene>/sparse/manhattan/<sub>/cameras.txt
// and the image named images[im]; its loader filters pairs['scene_id'] against scene names. This
// does the same and checks every file it would open exists here (MegaDepth's SfM layout keeps the
// photos in <scene>/images).
const char* kDust3rMegaDepthConsumer = R"py(
import sys, os, numpy as np
out, root = sys.argv[1], sys.argv[2]
data = np.load(os.path.join(out, 'megadepth_pairs.npz'), allow_pickle=True)
scenes, images, pairs = data['scenes'], data['images'], data['pairs']
assert pairs.dtype.names == ('scene_id', 'im1_id', 'im2_id', 'score'), pairs.dtype
n, total = 0, 0.0
for scene, im1, im2, score in pairs:
    name, sub = scenes[scene].split()
    assert os.path.isfile(os.path.join(root, name, 'sparse', 'manhattan', sub, 'cameras.txt'))
    for im in (im1, im2):
        assert os.path.isfile(os.path.join(root, name, 'images', images[im])), images[im]
    assert im1 != im2 and 0 < score <= 1
    n += 1
    total += float(score)
keep = np.in1d(pairs['scene_id'], np.nonzero([s.startswith(('0001',)) for s in scenes])[0])
print('pairs', n, 'score_sum %.9f' % total, 'in_0001', int(keep.sum()))
)py";

// DUSt3R's ARKitScenes preprocessing reads <out>/<split>/scene_list.json, then per scene
// selected_pairs.npz: `selection` (vga_wide file names), `pairs` (index, index, score) and
// sky_direction_scene[0]; the loader takes pairs[:, :2].astype(int).
const char* kDust3rArkitConsumer = R"py(
import sys, os, json, numpy as np
out, root = sys.argv[1], sys.argv[2]
scenes = json.load(open(os.path.join(out, 'Training', 'scene_list.json')))
n, total, skies = 0, 0.0, set()
for scene in scenes:
    npz = np.load(os.path.join(out, 'Training', scene, 'selected_pairs.npz'))
    selection, pairs = npz['selection'], npz['pairs']
    skies.add(str(npz['sky_direction_scene'][0]))
    assert pairs.ndim == 2 and pairs.shape[1] == 3, pairs.shape
    for i, j in pairs[:, :2].astype(int):
        for k in (i, j):
            name = selection[k]
            assert name.startswith(scene + '_') and name.endswith('.png'), name
            assert os.path.isfile(os.path.join(root, scene, 'vga_wide', name)), name
            float(name.split('.png')[0].split('_')[1])  # the timestamp DUSt3R parses
    n += len(pairs)
    total += float(pairs[:, 2].sum())
print('scenes', len(scenes), 'pairs', n, 'score_sum %.9f' % total, 'sky', ','.join(sorted(skies)))
)py";

// The pair graph against the COLMAP model it came from: every image's rotation and focal length
// equal images.txt / cameras.txt, pairs are within range, and every two views of a tuple are a
// pair of the graph with IoU >= the bound.
const char* kPairGraphConsumer = R"py(
import sys, os, numpy as np
path, model, min_iou, views = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
g = np.load(path)
images, pairs = g['images'], g['pairs']
n = len(images)
assert g['cam_from_world'].shape == (n, 4, 4) and g['intrinsics'].shape == (n, 3, 3)
cams = {}
for line in open(os.path.join(model, 'cameras.txt')):
    if line.startswith('#') or not line.strip(): continue
    f = line.split(); cams[int(f[0])] = float(f[4])
worst_r, worst_f, matched = 0.0, 0.0, 0
lines = [l for l in open(os.path.join(model, 'images.txt')) if not l.startswith('#')]
for line in lines[0::2]:
    f = line.split()
    qw, qx, qy, qz = map(float, f[1:5]); t = np.array(list(map(float, f[5:8])))
    k = [i for i, p in enumerate(images) if os.path.basename(p) == f[9]]
    assert len(k) == 1, f[9]
    k = k[0]
    R = np.array([[1-2*(qy*qy+qz*qz), 2*(qx*qy-qw*qz), 2*(qx*qz+qw*qy)],
                  [2*(qx*qy+qw*qz), 1-2*(qx*qx+qz*qz), 2*(qy*qz-qw*qx)],
                  [2*(qx*qz-qw*qy), 2*(qy*qz+qw*qx), 1-2*(qx*qx+qy*qy)]]) / (qw*qw+qx*qx+qy*qy+qz*qz)
    T = g['cam_from_world'][k]
    worst_r = max(worst_r, np.abs(T[:3, :3] - R).max(), np.abs(T[:3, 3] - t).max())
    worst_f = max(worst_f, abs(g['intrinsics'][k][0, 0] - cams[int(f[8])]))
    matched += 1
assert (pairs['im1'] < pairs['im2']).all() and pairs['im2'].max() < n
edges = {(int(a), int(b)): float(i) for a, b, i in zip(pairs['im1'], pairs['im2'], pairs['iou'])}
tuples = g['tuples']
assert tuples.shape[1] == views, tuples.shape
worst_tuple_iou = 1.0
for t in tuples:
    assert len(set(t.tolist())) == views
    for x in range(views):
        for y in range(x + 1, views):
            a, b = sorted((int(t[x]), int(t[y])))
            worst_tuple_iou = min(worst_tuple_iou, edges[(a, b)])
assert worst_tuple_iou >= min_iou, worst_tuple_iou
assert np.allclose(g['tuple_min_iou'], [min(edges[tuple(sorted((int(t[x]), int(t[y]))))]
    for x in range(views) for y in range(x + 1, views)) for t in tuples])
print('images', n, 'matched', matched, 'pose_err %.2e' % worst_r, 'focal_err %.2e' % worst_f,
      'pairs', len(pairs), 'selected', int(pairs['selected'].sum()), 'tuples', len(tuples),
      'worst_tuple_iou %.3f' % worst_tuple_iou)
)py";

// xvc_catalogue.py: IoU recomputed from the decoded visible sets equals the stored one; pandas
// tables agree with SQL counts; the crop Dataset yields 256x256 RGB tensors.
const char* kReaderConsumer = R"py(
import sys, sqlite3, numpy as np
import xvc_catalogue as xc
path, want_crops = sys.argv[1], sys.argv[2] == 'crops'
cat = xc.Catalogue(path)
pairs = cat.pairs()
vis = cat.visibility()
worst = max(abs(xc.iou(vis[a], vis[b]) - i) for a, b, i in zip(pairs.image1_id, pairs.image2_id, pairs.iou))
n_sql = sqlite3.connect(path).execute('SELECT COUNT(*) FROM pairs WHERE selected = 1').fetchone()[0]
assert len(cat.pairs(selected=True)) == n_sql
images = cat.images()
assert len(images) == len(cat.table('images'))
out = ['pairs', len(pairs), 'selected', n_sql, 'images', len(images), 'iou_err %.1e' % worst]
if want_crops:
    ds = xc.CropPairsDataset(cat)
    assert len(ds) > 0
    a, b, info = ds[len(ds) - 1]
    assert tuple(a.shape) == (3, 256, 256) and tuple(b.shape) == (3, 256, 256), a.shape
    assert 0.0 <= float(a.min()) and float(a.max()) <= 1.0 and float(a.std()) > 0.01
    out += ['crop_pairs', len(ds), 'scene', info['scene']]
print(*out)
)py";

double Figure(const std::string& output, const std::string& key) {
  const size_t at = output.find(key + " ");
  return at == std::string::npos ? std::nan("") : std::atof(output.c_str() + at + key.size() + 1);
}

TEST(Exports, SacreCoeurAsDust3rMegaDepthPairsAndAsAPairGraphWithTuples) {
  test::TempDir dir;
  const std::string catalogue = dir.File("c.sqlite");
  const std::string manifest = test::SourceDir() + "/data-manifests/fixture-sacre-coeur.yaml";
  const std::string root = test::FixturesDir() + "/real-photos/megadepth-layout";
  test::RunStagesOn(
      catalogue, {{"ingest", {"--manifest", manifest}},
                  {"visibility",
                   {"--model", "balls", "--ball-radius-nn", "2.0", "--ball-margin-radii", "2.0"}},
                  {"overlap", {"--min-iou", "0.05"}},
                  {"select", {"--min-score", "0.1", "--suppress-iou", "0.75"}}});
  if (HasFatalFailure()) return;
  Catalogue c(catalogue);
  const SelectedPairs selected = Selected(&c);
  ASSERT_GT(selected.count, 0);

  test::CommandResult r =
      RunStage("export", {"--catalogue", catalogue, "--format", "dust3r", "--out", dir.File("d")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  // The fixture holds the SfM model and photos, not MegaDepth_v1's depth maps DUSt3R also reads.
  EXPECT_NE(r.output.find("1 of 1 exported scenes lack some of it under " + root +
                          ": 0001/0 (dense0/imgs, dense0/depths)"),
            std::string::npos)
      << r.output;
  r = RunPython(dir, "megadepth.py", kDust3rMegaDepthConsumer, {dir.File("d"), root});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::printf("[figures] sacre-coeur as DUSt3R MegaDepth pairs: %s", r.output.c_str());
  EXPECT_EQ(Figure(r.output, "pairs"), selected.count);
  EXPECT_NEAR(Figure(r.output, "score_sum"), selected.score_sum, 1e-9);
  EXPECT_EQ(Figure(r.output, "in_0001"), selected.count);

  // Every candidate, not only the selected ones.
  r = RunStage("export", {"--catalogue", catalogue, "--format", "dust3r", "--all-candidates",
                          "--out", dir.File("all")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  r = RunPython(dir, "megadepth.py", kDust3rMegaDepthConsumer, {dir.File("all"), root});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(Figure(r.output, "pairs"), Selected(&c, false).count);

  r = RunStage("export",
               {"--catalogue", catalogue, "--format", "pair-graph", "--views", "3",
                "--tuple-min-iou", "0.1", "--tuple-seeds-all", "--out", dir.File("graph.npz")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  r = RunPython(dir, "graph.py", kPairGraphConsumer,
                {dir.File("graph.npz"), root + "/0001/sparse/manhattan/0", "0.1", "3"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::printf("[figures] sacre-coeur pair graph: %s", r.output.c_str());
  EXPECT_EQ(Figure(r.output, "matched"), 10);
  EXPECT_LT(Figure(r.output, "pose_err"), 1e-9);
  EXPECT_LT(Figure(r.output, "focal_err"), 1e-9);
  EXPECT_EQ(Figure(r.output, "pairs"), Selected(&c, false).count);
  EXPECT_GE(Figure(r.output, "tuples"), 1);

  r = RunPython(dir, "reader.py", kReaderConsumer, {catalogue, "tables"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::printf("[figures] sacre-coeur through xvc_catalogue.py: %s", r.output.c_str());
  EXPECT_LT(Figure(r.output, "iou_err"), 1e-6);
  EXPECT_EQ(Figure(r.output, "pairs"), Selected(&c, false).count);

  // Hostile catalogues (copies, tampered): params that do not fit the camera model, a pair whose
  // images are in two scenes, an image path that is not valid UTF-8. Named errors, never a crash
  // or intrinsics read past a buffer; U+FFFD where the bytes are not UTF-8.
  auto tampered = [&](const std::string& name, const std::string& sql) {
    const std::string copy = dir.File(name);
    fs::copy_file(catalogue, copy, fs::copy_options::overwrite_existing);
    Database db(copy, false);
    db.Execute(sql);
    return copy;
  };
  for (const auto& [params, count] :
       std::vector<std::pair<std::string, std::string>>{{"[]", "0"}, {"[1000, 500]", "2"}}) {
    const std::string copy =
        tampered("params.sqlite", "UPDATE images SET params = '" + params +
                                      "' WHERE image_id = (SELECT MIN(image_id) FROM images)");
    r = RunStage("export",
                 {"--catalogue", copy, "--format", "pair-graph", "--out", dir.File("bad.npz")});
    EXPECT_EQ(r.exit_code, 2) << r.output;
    EXPECT_NE(r.output.find("params, the catalogue holds " + count), std::string::npos) << r.output;
  }
  const std::string two_scenes = tampered(
      "scenes.sqlite",
      "INSERT INTO scenes(dataset_id, name, path) SELECT dataset_id, 'other', 'other' FROM "
      "datasets; INSERT INTO images(scene_id, path, width, height, camera_model, params, qw, qx, "
      "qy, qz, tx, ty, tz) SELECT MAX(scene_id), 'x.jpg', 10, 10, 'PINHOLE', '[5, 5, 5, 5]', 1, 0, "
      "0, 0, 0, 0, 0 FROM scenes; UPDATE pairs SET image2_id = (SELECT MAX(image_id) FROM images) "
      "WHERE pair_id = (SELECT MIN(pair_id) FROM pairs)");
  for (const std::string format : {"pair-graph", "dust3r"}) {
    std::vector<std::string> args = {"--catalogue", two_scenes, "--format",
                                     format,        "--out",    dir.File("two-" + format)};
    if (format == "dust3r") args.push_back("--all-candidates");
    r = RunStage("export", args);
    EXPECT_EQ(r.exit_code, 2) << r.output;
    EXPECT_NE(r.output.find("which is not an image of scene"), std::string::npos) << r.output;
    EXPECT_EQ(r.output.find("unordered_map"), std::string::npos) << r.output;
  }
  const std::string not_utf8 = tampered(
      "utf8.sqlite",
      "UPDATE images SET path = CAST(X'6162EDA080F4908080C0AF2E6A7067' AS TEXT) WHERE image_id "
      "= (SELECT MIN(image_id) FROM images)");
  r = RunStage("export",
               {"--catalogue", not_utf8, "--format", "pair-graph", "--out", dir.File("utf8.npz")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  r = RunPython(
      dir, "utf8.py",
      "import sys, numpy as np\nnames = [str(n) for n in np.load(sys.argv[1])['images']]\n"
      "print('replaced', sum(n.count('\\ufffd') for n in names), names[0].encode())\n",
      {dir.File("utf8.npz")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("replaced "), std::string::npos) << r.output;
  EXPECT_GE(Figure(r.output, "replaced"), 3) << r.output;

  // Mistakes: an option of another format, a kind DUSt3R has no loader for.
  r = RunStage("export", {"--catalogue", catalogue, "--format", "croco", "--views", "3", "--out",
                          dir.File("x.txt")});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--format pair-graph only"), std::string::npos) << r.output;
  const std::string colmap = dir.File("colmap.sqlite");
  test::RunStagesOn(
      colmap,
      {{"ingest",
        {"--manifest", test::SourceDir() + "/data-manifests/fixture-maupertuis-colmap.yaml"}}});
  r = RunStage("export", {"--catalogue", colmap, "--format", "dust3r", "--out", dir.File("m")});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("ARKitScenes and MegaDepth only"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("--format pair-graph"), std::string::npos) << r.output;
}

TEST(Exports, RenderedRoomsAsDust3rArkitScenesPairsAndCropsAsATorchDataset) {
  test::TempDir dir;
  const std::vector<std::string> ids = {"6001", "6002"};
  const std::string root = dir.File("raw/Training");
  test::RenderSmallScenes(root, ids, 24);
  test::WriteText(
      dir.File("manifest.yaml"),
      "name: rooms\nkind: arkitscenes\nroot: raw/Training\nscenes: [\"6001\", \"6002\"]\n");
  const std::string catalogue = dir.File("work/c.sqlite");
  test::RunStagesOn(catalogue, {{"ingest", {"--manifest", dir.File("manifest.yaml")}},
                                {"visibility", {}},
                                {"overlap", {}},
                                {"select", {}},
                                {"crops", {}},
                                {"extract", {"--out", dir.File("work/crops"), "--no-progress"}}});
  if (HasFatalFailure()) return;
  SelectedPairs selected;
  {
    Catalogue c(catalogue);
    selected = Selected(&c);
  }
  ASSERT_GT(selected.count, 0);
  test::CommandResult r =
      RunStage("export", {"--catalogue", catalogue, "--format", "dust3r", "--out", dir.File("d")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  r = RunPython(dir, "arkit.py", kDust3rArkitConsumer, {dir.File("d"), root});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::printf("[figures] rendered rooms as DUSt3R ARKitScenes pairs: %s", r.output.c_str());
  EXPECT_EQ(Figure(r.output, "scenes"), 2);
  EXPECT_EQ(Figure(r.output, "pairs"), selected.count);
  EXPECT_NEAR(Figure(r.output, "score_sum"), selected.score_sum, 1e-9);
  EXPECT_NE(r.output.find("sky UP\n"), std::string::npos) << "the renderer holds cameras upright";

  // A tampered scene name would make the ARKitScenes layout write outside --out: left out, named.
  {
    fs::copy_file(catalogue, dir.File("tampered.sqlite"));
    Database db(dir.File("tampered.sqlite"), false);
    db.Execute("UPDATE scenes SET name = '../../escape' WHERE name = '6001'");
  }
  r = RunStage("export", {"--catalogue", dir.File("tampered.sqlite"), "--format", "dust3r", "--out",
                          dir.File("d2")});
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("left out ../../escape: the scene name is not a folder below --out"),
            std::string::npos)
      << r.output;
  EXPECT_FALSE(fs::exists(dir.File("escape")));
  EXPECT_TRUE(fs::exists(dir.File("d2/Training/6002/selected_pairs.npz")));

  // The catalogue and its crops moved together still read: crop paths are relative, and the
  // extraction's recorded configuration too (nothing is extracted again).
  fs::rename(dir.path() / "work", dir.path() / "moved");
  r = RunStage("extract", {"--catalogue", dir.File("moved/c.sqlite"), "--out",
                           dir.File("moved/crops"), "--no-progress"});
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("0 done, 2 skipped"), std::string::npos) << r.output;
  r = RunPython(dir, "reader.py", kReaderConsumer, {dir.File("moved/c.sqlite"), "crops"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::printf("[figures] rendered rooms through xvc_catalogue.py: %s", r.output.c_str());
  EXPECT_LT(Figure(r.output, "iou_err"), 1e-6);
  EXPECT_GT(Figure(r.output, "crop_pairs"), 0);
  r = RunStage("extract", {"--catalogue", dir.File("moved/c.sqlite"), "--out",
                           dir.File("moved/crops"), "--check"});
  EXPECT_EQ(r.exit_code, 0) << r.output;

  // Every python block of the docs runs as it stands, from a folder laid out as the docs assume:
  // xvc/scripts, work/catalogue.sqlite (these rooms, crops extracted) and graph.npz.
  const fs::path sandbox = dir.path() / "snippets";
  fs::create_directories(sandbox / "xvc");
  fs::create_directory_symlink(fs::path(test::SourceDir()) / "scripts", sandbox / "xvc/scripts");
  fs::create_directory_symlink(dir.path() / "moved", sandbox / "work");
  for (const char* suffix : {"", "-wal"})
    if (fs::exists(dir.File("moved/c.sqlite") + suffix))
      fs::copy_file(dir.File("moved/c.sqlite") + suffix,
                    dir.File("moved/catalogue.sqlite") + suffix);
  r = RunStage("export", {"--catalogue", dir.File("moved/c.sqlite"), "--format", "pair-graph",
                          "--views", "3", "--out", (sandbox / "graph.npz").string()});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::vector<fs::path> docs = {fs::path(test::SourceDir()) / "README.md"};
  for (const auto& entry : fs::directory_iterator(fs::path(test::SourceDir()) / "docs"))
    if (entry.path().extension() == ".md") docs.push_back(entry.path());
  std::sort(docs.begin(), docs.end());
  int snippets = 0;
  for (const fs::path& doc : docs) {
    const std::string text = ReadFileToString(doc.string());
    const std::string open = "```python\n";
    for (size_t at = text.find(open); at != std::string::npos; at = text.find(open, at)) {
      const size_t end = text.find("```", at + open.size());
      ASSERT_NE(end, std::string::npos) << doc << ": a python block is not closed";
      const std::string code = text.substr(at + open.size(), end - at - open.size());
      at = end + 3;
      const std::string name = "snippet" + std::to_string(++snippets) + ".py";
      test::WriteText((sandbox / name).string(), code);
      r = test::RunCommand("cd '" + sandbox.string() + "' && /usr/bin/python3 " + name + " 2>&1");
      EXPECT_EQ(r.exit_code, 0) << doc << ", python block " << snippets << ":\n"
                                << code << "\n"
                                << r.output;
    }
  }
  EXPECT_GE(snippets, 2);
}

// The Python reader on a catalogue without images, and on one in a folder its user cannot write
// (WAL mode needs a -shm file beside the database: opened as immutable, as the stages do).
TEST(Exports, PythonReaderOnEmptyAndReadOnlyCatalogues) {
  test::TempDir dir;
  const std::string catalogue = dir.File("ro/c.sqlite");
  {
    Catalogue c(catalogue);
    c.UpsertDataset("d", "colmap", "/data");
  }
  const std::string script =
      "import sys\nimport xvc_catalogue as xc\ncat = xc.Catalogue(sys.argv[1])\n"
      "print('images', len(cat.images()), 'pairs', len(cat.pairs()))\n";
  test::CommandResult r = RunPython(dir, "empty.py", script, {catalogue});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(Figure(r.output, "images"), 0) << r.output;
  if (::geteuid() != 0 || test::RunCommand("id nobody >/dev/null 2>&1").exit_code != 0)
    GTEST_SKIP() << "the read-only case runs as root (to switch to the user nobody)";
  fs::permissions(dir.path(), fs::perms::owner_all | fs::perms::group_read | fs::perms::group_exec |
                                  fs::perms::others_read | fs::perms::others_exec);
  fs::permissions(dir.File("ro"),
                  fs::perms::owner_all | fs::perms::others_read | fs::perms::others_exec);
  r = test::RunCommand(
      "cd / && setpriv --reuid=nobody --regid=nogroup --clear-groups env "
      "PYTHONPATH='" +
      test::SourceDir() + "/scripts' /usr/bin/python3 '" + dir.File("empty.py") + "' '" +
      catalogue + "' 2>&1");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(Figure(r.output, "images"), 0) << r.output;
  EXPECT_EQ(r.output.find("not an xvc catalogue"), std::string::npos) << r.output;
}

// DUSt3R's rule for how the device was held, on cameras looking along +x with the image's y axis
// down (upright), then turned about the optical axis.
TEST(Exports, SkyDirectionFollowsHowTheDeviceWasHeld) {
  Eigen::Matrix3d world_from_cam;
  world_from_cam.col(0) = Eigen::Vector3d(0, -1, 0);  // image x
  world_from_cam.col(1) = Eigen::Vector3d(0, 0, -1);  // image y: down
  world_from_cam.col(2) = Eigen::Vector3d(1, 0, 0);   // optical axis
  auto poses = [&](double roll_deg) {
    std::vector<Rigid3d> result;
    for (const double jitter : {-10.0, 0.0, 12.0}) {
      const Eigen::Matrix3d turned =
          world_from_cam *
          Eigen::AngleAxisd((roll_deg + jitter) * M_PI / 180, Eigen::Vector3d::UnitZ()).matrix();
      result.emplace_back(Eigen::Quaterniond(turned.transpose()), Eigen::Vector3d(0, 0, 1));
    }
    return result;
  };
  EXPECT_EQ(SkyDirection(poses(0)), "UP");
  EXPECT_EQ(SkyDirection(poses(90)), "LEFT");
  EXPECT_EQ(SkyDirection(poses(-90)), "RIGHT");
  EXPECT_EQ(SkyDirection(poses(180)), "DOWN");
}

}  // namespace
}  // namespace xvc
