#include "stages/catalogue/catalogue.h"

#include <gtest/gtest.h>

#include <filesystem>

#include "geometry/error.h"
#include "stages/catalogue/merge.h"
#include "tests/stages/catalogue/records.h"
#include "tests/test_util.h"

namespace xvc {
namespace {

using test::Image;

// A new catalogue has the current schema, WAL journal and foreign keys on.
TEST(Catalogue, CreatesSchemaWithWalAndForeignKeys) {
  test::TempDir dir;
  Catalogue catalogue(dir.File("c.sqlite"));
  EXPECT_EQ(catalogue.SchemaVersion(), Catalogue::kSchemaVersion);
  Statement mode = catalogue.db().Prepare("PRAGMA journal_mode");
  ASSERT_TRUE(mode.Step());
  EXPECT_EQ(mode.ColumnText(0), "wal");
  Statement fk = catalogue.db().Prepare("PRAGMA foreign_keys");
  ASSERT_TRUE(fk.Step());
  EXPECT_EQ(fk.ColumnInt(0), 1);
  // Reopening migrates nothing and keeps the version.
  Catalogue again(dir.File("c.sqlite"));
  EXPECT_EQ(again.SchemaVersion(), Catalogue::kSchemaVersion);
}

// A file of a newer schema, or a SQLite file that is not a catalogue, is refused with a clear
// message.
TEST(Catalogue, RefusesNewerOrForeignFiles) {
  test::TempDir dir;
  // A newer version, and a damaged version value (named as such, not by the parser: "stoi").
  for (const auto& [version, message] : std::vector<std::pair<std::string, std::string>>{
           {"99", "newer than this build"}, {"abc", "schema version 'abc' is not a number"}}) {
    const std::string path = dir.File("v" + version + ".sqlite");
    {
      Catalogue catalogue(path);
      catalogue.db().Execute("UPDATE meta SET value = '" + version +
                             "' WHERE key = 'schema_version'");
    }
    try {
      Catalogue catalogue(path);
      FAIL() << version;
    } catch (const std::runtime_error& e) {
      EXPECT_NE(std::string(e.what()).find(message), std::string::npos) << e.what();
    }
  }
  {
    Database db(dir.File("other.sqlite"), true);
    db.Execute("CREATE TABLE t (x)");
  }
  EXPECT_THROW(Catalogue(dir.File("other.sqlite")), std::runtime_error);
}

// Images round-trip (pose, intrinsics); replacing a scene's images removes their visibility and
// pairs.
TEST(Catalogue, ImagesRoundTripAndCascade) {
  test::TempDir dir;
  Catalogue catalogue(dir.File("c.sqlite"));
  const int64_t dataset = catalogue.UpsertDataset("d", "arkitscenes", "/data");
  const int64_t scene = catalogue.UpsertScene(dataset, "s1", "s1", "s1/mesh.ply");
  const std::vector<int64_t> ids = catalogue.ReplaceImages(scene, {Image("a.png"), Image("b.png")});
  const auto images = catalogue.Images(scene);
  ASSERT_EQ(images.size(), 2u);
  EXPECT_EQ(images[1].path, "b.png");
  EXPECT_EQ(images[0].params, (std::vector<double>{500, 501, 320, 240}));
  EXPECT_LT((images[0].cam_from_world.RotationMatrix() - Image("a").cam_from_world.RotationMatrix())
                .norm(),
            1e-12);
  EXPECT_EQ(images[0].Pinhole().fy, 501);
  catalogue.ReplaceVisibility(scene, {{ids[0], {1, 5, 900000}}, {ids[1], {5}}});
  EXPECT_EQ(catalogue.Visibility(scene).at(ids[0]), (VisibleSet{1, 5, 900000}));
  PairRecord pair;
  pair.image1_id = ids[0];
  pair.image2_id = ids[1];
  pair.iou = 0.25;
  catalogue.ReplacePairs(scene, {pair});
  catalogue.SetSelected(scene, {catalogue.Pairs(scene)[0].pair_id});
  EXPECT_TRUE(catalogue.Pairs(scene)[0].selected);
  // image1 < image2 is enforced by the schema.
  PairRecord reversed = pair;
  std::swap(reversed.image1_id, reversed.image2_id);
  EXPECT_THROW(catalogue.ReplacePairs(scene, {reversed}), std::runtime_error);
  catalogue.ReplaceImages(scene, {Image("c.png")});
  EXPECT_TRUE(catalogue.Visibility(scene).empty());
  EXPECT_TRUE(catalogue.Pairs(scene).empty());
  // EnsureScene leaves an existing scene alone.
  catalogue.EnsureScene(dataset, "s1", "other");
  EXPECT_EQ(catalogue.Scenes()[0].geometry_path, "s1/mesh.ply");
}

// A scene with one selected pair and one extracted crop pair at `crops`/x_{1,2}.jpg.
void AddSceneWithExtractedCrop(Catalogue* catalogue, const std::string& crops) {
  const int64_t dataset = catalogue->UpsertDataset("d", "arkitscenes", "/data");
  const int64_t scene = catalogue->UpsertScene(dataset, "s1", "s1", "s1/mesh.ply");
  const std::vector<int64_t> ids =
      catalogue->ReplaceImages(scene, {Image("a.png"), Image("b.png")});
  PairRecord pair;
  pair.image1_id = ids[0];
  pair.image2_id = ids[1];
  pair.iou = 0.5;
  pair.selected = true;
  catalogue->ReplacePairs(scene, {pair});
  CropPairRecord crop_pair;
  crop_pair.pair_id = catalogue->Pairs(scene)[0].pair_id;
  crop_pair.status = "ok";
  crop_pair.source = "geometry";
  CropRecord crop;
  crop.pair_id = crop_pair.pair_id;
  crop.rect1 = crop.rect2 = {0, 0, 64, 64};
  crop.quality = 1;
  crop.projected_precision = 0.75;
  crop.projected_count = 8;
  crop.path1 = crops + "/x_1.jpg";
  crop.path2 = crops + "/x_2.jpg";
  catalogue->ReplaceCrops(scene, {crop_pair}, {crop});
  catalogue->RecordWrittenFiles("d", "s1", {crop.path1, crop.path2});
}

std::string StoredColumn(Catalogue* catalogue, const std::string& sql) {
  Statement s = catalogue->db().Prepare(sql);
  return s.Step() ? s.ColumnText(0) : "";
}

// Paths of extracted crops and written files are stored relative to the catalogue's folder: a
// catalogue moved with its crops finds them; a merge rebases a shard's paths; a catalogue of
// schema 4 (absolute paths) is migrated to relative ones.
TEST(Catalogue, CropPathsAreRelativeSoTheCatalogueCanMove) {
  test::TempDir dir;
  namespace fs = std::filesystem;
  fs::create_directories(dir.path() / "a");
  {
    Catalogue catalogue(dir.File("a/c.sqlite"));
    AddSceneWithExtractedCrop(&catalogue, dir.File("a/crops"));
    EXPECT_EQ(StoredColumn(&catalogue, "SELECT path1 FROM crops"), "crops/x_1.jpg");
    EXPECT_EQ(StoredColumn(&catalogue, "SELECT path FROM written_files ORDER BY path"),
              "crops/x_1.jpg");
  }
  fs::rename(dir.path() / "a", dir.path() / "moved");
  {
    Catalogue moved(dir.File("moved/c.sqlite"));
    const std::vector<CropRecord> crops = moved.Crops(moved.Scenes()[0].scene_id);
    ASSERT_EQ(crops.size(), 1u);
    EXPECT_EQ(crops[0].path1, dir.File("moved/crops/x_1.jpg"));
    EXPECT_EQ(moved.WrittenFiles(dir.File("moved/crops/")),
              (std::vector<std::string>{dir.File("moved/crops/x_1.jpg"),
                                        dir.File("moved/crops/x_2.jpg")}));
    EXPECT_TRUE(moved.IsWrittenFile(dir.File("moved/crops/x_2.jpg")));
    EXPECT_TRUE(moved.WrittenFiles(dir.File("a/crops/")).empty());
  }
  // A shard in its own folder, its crops in a shared one beside it: merged into a third folder,
  // the stored paths are rebased and still name the same files.
  fs::create_directories(dir.path() / "shard");
  {
    Catalogue shard(dir.File("shard/c.sqlite"));
    AddSceneWithExtractedCrop(&shard, dir.File("shared/crops"));
    EXPECT_EQ(StoredColumn(&shard, "SELECT path1 FROM crops"), "../shared/crops/x_1.jpg");
  }
  fs::create_directories(dir.path() / "all" / "deep");
  MergeCatalogues(dir.File("all/deep/m.sqlite"), {dir.File("shard/c.sqlite")});
  {
    Catalogue merged(dir.File("all/deep/m.sqlite"));
    EXPECT_EQ(StoredColumn(&merged, "SELECT path1 FROM crops"), "../../shared/crops/x_1.jpg");
    EXPECT_EQ(merged.Crops(merged.Scenes()[0].scene_id)[0].path2, dir.File("shared/crops/x_2.jpg"));
    EXPECT_TRUE(merged.IsWrittenFile(dir.File("shared/crops/x_1.jpg")));
  }
  // Schema 4 stored absolute paths: opening migrates them.
  {
    Catalogue old(dir.File("old.sqlite"));
    AddSceneWithExtractedCrop(&old, dir.File("crops"));
    old.db().Execute(
        "UPDATE crops SET path1 = xvc_resolve(path1), path2 = xvc_resolve(path2); UPDATE "
        "written_files SET path = xvc_resolve(path); ALTER TABLE crops DROP COLUMN "
        "projected_precision; ALTER TABLE crops DROP COLUMN projected_count; UPDATE meta SET "
        "value = '4' WHERE key = 'schema_version'");
    EXPECT_EQ(StoredColumn(&old, "SELECT path1 FROM crops"), dir.File("crops/x_1.jpg"));
  }
  Catalogue migrated(dir.File("old.sqlite"));
  EXPECT_EQ(migrated.SchemaVersion(), Catalogue::kSchemaVersion);
  EXPECT_EQ(StoredColumn(&migrated, "SELECT path2 FROM crops"), "crops/x_2.jpg");
  EXPECT_EQ(StoredColumn(&migrated, "SELECT path FROM written_files ORDER BY path"),
            "crops/x_1.jpg");
  // Schema 4 had no projected judge: the migrated crop has none; written since, it round-trips,
  // and merging keeps it.
  EXPECT_FALSE(migrated.Crops(migrated.Scenes()[0].scene_id)[0].projected_precision.has_value());
  {
    Catalogue merged(dir.File("all/deep/m.sqlite"));
    const CropRecord m = merged.Crops(merged.Scenes()[0].scene_id)[0];
    EXPECT_EQ(m.projected_count, 8);
    EXPECT_EQ(m.projected_precision, 0.75);
  }
}

// A schema-5 catalogue (before the projected judge) opens with the new columns empty.
TEST(Catalogue, SchemaFiveGainsTheProjectedJudgeEmpty) {
  test::TempDir dir;
  {
    Catalogue old(dir.File("c.sqlite"));
    AddSceneWithExtractedCrop(&old, dir.File("crops"));
    old.db().Execute(
        "ALTER TABLE crops DROP COLUMN projected_precision; ALTER TABLE crops DROP COLUMN "
        "projected_count; UPDATE meta SET value = '5' WHERE key = 'schema_version'");
  }
  Catalogue migrated(dir.File("c.sqlite"));
  EXPECT_EQ(migrated.SchemaVersion(), 6);
  const CropRecord crop = migrated.Crops(migrated.Scenes()[0].scene_id)[0];
  EXPECT_FALSE(crop.projected_precision.has_value());
  EXPECT_EQ(crop.projected_count, 0);
  EXPECT_EQ(crop.rect2.right, 64);
}

// Every reader of an image's params checks them against its camera model: a tampered row is an
// error naming the catalogue, the image and the counts (the pair-graph export crashed on [] and
// read past the buffer on two values). Imported crops' images (UNKNOWN) hold none.
TEST(Catalogue, ImageParamsAreCheckedAgainstTheCameraModel) {
  test::TempDir dir;
  Catalogue catalogue(dir.File("c.sqlite"));
  const int64_t dataset = catalogue.UpsertDataset("d", "colmap", "/data");
  const int64_t scene = catalogue.UpsertScene(dataset, "s1", "s1", "");
  catalogue.ReplaceImages(scene, {Image("a.png")});
  for (const auto& [params, problem] : std::vector<std::pair<std::string, std::string>>{
           {"[]", "camera model PINHOLE takes 4 params, the catalogue holds 0"},
           {"[500, 501]", "camera model PINHOLE takes 4 params, the catalogue holds 2"},
           {"[500, \"x\", 1, 2]", "hold a non-number"},
           {"{}", "are not a list"},
           {"oops", "are not a list"}}) {
    catalogue.db().Prepare("UPDATE images SET params = ?1").Bind(1, params).Run();
    try {
      catalogue.Images(scene);
      ADD_FAILURE() << params << " was accepted";
    } catch (const DataError& error) {
      const std::string message = error.what();
      EXPECT_NE(message.find(dir.File("c.sqlite")), std::string::npos) << message;
      EXPECT_NE(message.find("image a.png"), std::string::npos) << message;
      EXPECT_NE(message.find(problem), std::string::npos) << message;
    }
  }
  catalogue.db().Execute("UPDATE images SET params = '[]', camera_model = 'UNKNOWN'");
  EXPECT_TRUE(catalogue.Images(scene)[0].params.empty());
  catalogue.db().Execute("UPDATE images SET params = '[1, 2, 3]', camera_model = 'FISHEYE9'");
  EXPECT_THROW(catalogue.Images(scene), DataError);
}

// Only ingest and import create catalogues: a 0-byte file (or any SQLite file without xvc's meta
// table) given to a later stage is refused and left as it was.
TEST(Catalogue, EmptyFileIsNotAnExistingCatalogue) {
  test::TempDir dir;
  test::WriteText(dir.File("empty.sqlite"), "");
  for (const auto mode : {Catalogue::OpenMode::kExisting, Catalogue::OpenMode::kReadOnly}) {
    try {
      Catalogue catalogue(dir.File("empty.sqlite"), mode);
      ADD_FAILURE() << "an empty file opened as a catalogue";
    } catch (const std::runtime_error& error) {
      EXPECT_NE(std::string(error.what()).find("not an xvc catalogue"), std::string::npos)
          << error.what();
    }
  }
  EXPECT_EQ(std::filesystem::file_size(dir.File("empty.sqlite")), 0u);
  Catalogue created(dir.File("empty.sqlite"), Catalogue::OpenMode::kCreate);
  EXPECT_EQ(created.SchemaVersion(), Catalogue::kSchemaVersion);
}

// An image that sees nothing (a frame facing no mesh, a camera inside a ball) is stored as an empty
// set, not refused by the NOT NULL column, and reads back empty beside its neighbours.
TEST(Catalogue, EmptyVisibleSetIsStored) {
  test::TempDir dir;
  Catalogue catalogue(dir.File("c.sqlite"));
  const int64_t dataset = catalogue.UpsertDataset("d", "arkitscenes", "/data");
  const int64_t scene = catalogue.UpsertScene(dataset, "s1", "s1", "s1/mesh.ply");
  const std::vector<int64_t> ids = catalogue.ReplaceImages(scene, {Image("a.png"), Image("b.png")});
  ASSERT_NO_THROW(catalogue.ReplaceVisibility(scene, {{ids[0], {}}, {ids[1], {3, 4}}}));
  const auto sets = catalogue.Visibility(scene);
  ASSERT_EQ(sets.size(), 2u);
  EXPECT_TRUE(sets.at(ids[0]).empty());
  EXPECT_EQ(sets.at(ids[1]), (VisibleSet{3, 4}));
}

// The visibility blob coding is lossless, including large gaps and an empty set.
TEST(Catalogue, SortedIdCodingRoundTrips) {
  std::vector<VisibleSet> cases = {{}, {0}, {0, 1, 2, 3}, {127, 128, 16383, 16384, 4000000000u}};
  VisibleSet many;
  for (uint32_t v = 0; v < 100000; v += 1 + v % 7) many.push_back(v);
  cases.push_back(many);
  for (const VisibleSet& ids : cases) EXPECT_EQ(DecodeSortedIds(EncodeSortedIds(ids)), ids);
  EXPECT_LT(EncodeSortedIds(many).size(), many.size() * 2);  // dense sets cost about a byte per id
  EXPECT_THROW(DecodeSortedIds({0x80}), std::runtime_error);
}

// A transaction that is not committed leaves nothing behind.
TEST(Catalogue, UncommittedTransactionRollsBack) {
  test::TempDir dir;
  Catalogue catalogue(dir.File("c.sqlite"));
  {
    Transaction transaction(&catalogue.db());
    catalogue.UpsertDataset("d", "arkitscenes", "/data");
  }
  EXPECT_TRUE(catalogue.Datasets().empty());
}

}  // namespace
}  // namespace xvc
