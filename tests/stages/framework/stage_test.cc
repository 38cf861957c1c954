#include "stages/framework/stage.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <set>

#include "geometry/error.h"
#include "stages/catalogue/catalogue.h"
#include "tests/test_util.h"

namespace xvc {
namespace {

// A --units entry names a unit, its scene, or a folder of either: "0001" is every COLMAP model of a
// photo folder ("0001/0", "0001/1"), never "00011" or another dataset's "0001x". An entry that
// matches nothing lists the scenes there are.
TEST(StageInputs, UnitsNameScenesOrTheirFolders) {
  EXPECT_TRUE(UnitMatches("d/0001/0", "d", "0001/0"));
  EXPECT_TRUE(UnitMatches("0001/0", "d", "0001/0"));
  EXPECT_TRUE(UnitMatches("0001", "d", "0001/0"));
  EXPECT_TRUE(UnitMatches("d/0001", "d", "0001/1"));
  EXPECT_TRUE(UnitMatches("d", "d", "0001/1"));
  EXPECT_FALSE(UnitMatches("0001", "d", "00011/0"));
  EXPECT_FALSE(UnitMatches("0001", "d", "0001x"));
  EXPECT_FALSE(UnitMatches("e/0001", "d", "0001/0"));
  EXPECT_FALSE(UnitMatches("0001/", "d", "0001/0"));
  EXPECT_FALSE(UnitMatches("", "d", "0001/0"));

  test::TempDir dir;
  Catalogue catalogue(dir.File("c.sqlite"));
  const int64_t dataset = catalogue.UpsertDataset("d", "megadepth", "/data");
  for (const char* scene : {"0001/0", "0001/1", "0002/0"})
    catalogue.UpsertScene(dataset, scene, scene, "");
  StageContext context{"visibility", "ingest", {}, {}, {}};
  context.common.catalogue = dir.File("c.sqlite");
  context.common.units = {"0001"};
  int not_eligible = 0;
  std::vector<std::string> selected;
  for (const WorkUnit& unit : SelectUnits(context, catalogue.Scenes(), &not_eligible))
    selected.push_back(unit.name);
  EXPECT_EQ(selected, (std::vector<std::string>{"d/0001/0", "d/0001/1"}));
  context.common.units = {"0003"};
  try {
    SelectUnits(context, catalogue.Scenes(), &not_eligible);
    FAIL() << "--units 0003 selected nothing without a word";
  } catch (const std::invalid_argument& error) {
    EXPECT_NE(std::string(error.what())
                  .find("--units: no scene '0003' in " + dir.File("c.sqlite") +
                        "; its scenes: d/0001/0, d/0001/1, d/0002/0"),
              std::string::npos)
        << error.what();
  }
}

// A mistyped --catalogue for a stage after ingest is an error naming the path (no empty file is
// left behind), and a --units entry that matches no scene is an error, not an empty run.
TEST(StageInputs, MissingCatalogueAndUnknownUnitsAreErrors) {
  test::TempDir dir;
  const std::string typo = dir.File("catalouge.sqlite");
  try {
    Catalogue catalogue(typo, Catalogue::OpenMode::kExisting);
    FAIL() << "opened a missing catalogue";
  } catch (const std::runtime_error& error) {
    EXPECT_NE(std::string(error.what()).find(typo), std::string::npos) << error.what();
  }
  EXPECT_FALSE(std::filesystem::exists(typo));

  Catalogue catalogue(dir.File("c.sqlite"));
  const int64_t dataset = catalogue.UpsertDataset("d", "arkitscenes", "/data");
  catalogue.UpsertScene(dataset, "s1", "s1", "");
  StageContext context{"visibility", "ingest", {}, {}, {}};
  context.common.catalogue = dir.File("c.sqlite");
  context.common.units = {"d/s1"};
  int not_eligible = 0;
  EXPECT_EQ(SelectUnits(context, catalogue.Scenes(), &not_eligible).size(), 1u);
  context.common.units = {"d/nosuch"};
  EXPECT_THROW(SelectUnits(context, catalogue.Scenes(), &not_eligible), std::invalid_argument);
  // A mistyped --dataset: the catalogue lists no scene of it.
  context.common.units.clear();
  context.common.dataset = "nosuch";
  try {
    SelectUnits(context, catalogue.Scenes("nosuch"), &not_eligible);
    FAIL() << "a dataset that matches nothing selected nothing without a word";
  } catch (const std::invalid_argument& error) {
    EXPECT_NE(std::string(error.what()).find("--dataset: no scene of a dataset 'nosuch'"),
              std::string::npos)
        << error.what();
  }
  context.common.dataset = "d";
  EXPECT_EQ(SelectUnits(context, catalogue.Scenes("d"), &not_eligible).size(), 1u);
}

// A catalogue opened read-only (the report's mode) reads, refuses writes, and needs the current
// schema; whether it is opened as immutable when its folder is not writable is checked end to end
// by the report test (as an unprivileged user).
TEST(StageInputs, ReadOnlyCatalogueReadsAndRefusesWrites) {
  test::TempDir dir;
  const std::string path = dir.File("c.sqlite");
  {
    Catalogue catalogue(path);
    catalogue.UpsertDataset("d", "arkitscenes", "/data");
  }
  {
    Catalogue catalogue(path, Catalogue::OpenMode::kReadOnly);
    ASSERT_EQ(catalogue.Datasets().size(), 1u);
    EXPECT_EQ(catalogue.Datasets()[0].name, "d");
    EXPECT_THROW(catalogue.UpsertDataset("e", "arkitscenes", "/data"), std::runtime_error);
  }
  {
    Catalogue catalogue(path);
    catalogue.db().Execute("UPDATE meta SET value = '3' WHERE key = 'schema_version'");
  }
  try {
    Catalogue catalogue(path, Catalogue::OpenMode::kReadOnly);
    FAIL() << "read an old schema without migrating it";
  } catch (const std::runtime_error& error) {
    EXPECT_NE(std::string(error.what()).find("cannot be migrated"), std::string::npos)
        << error.what();
  }
  EXPECT_THROW(Catalogue(dir.File("missing.sqlite"), Catalogue::OpenMode::kReadOnly),
               std::runtime_error);
  EXPECT_FALSE(std::filesystem::exists(dir.File("missing.sqlite")));
}

// Shards partition any unit list: every unit lands in exactly one shard.
TEST(Shard, PartitionsUnits) {
  std::vector<std::string> units;
  for (int i = 0; i < 500; ++i) units.push_back("d/" + std::to_string(41000000 + i));
  for (int n : {1, 2, 3, 7}) {
    std::vector<int> sizes(n, 0);
    for (const auto& unit : units) {
      int owners = 0;
      for (int k = 0; k < n; ++k) {
        if (ShardSpec::Parse(std::to_string(k) + "/" + std::to_string(n)).Contains(unit)) {
          ++owners;
          ++sizes[k];
        }
      }
      EXPECT_EQ(owners, 1) << unit;
    }
    for (int size : sizes) EXPECT_GT(size, 500 / n / 2);  // roughly balanced
  }
  EXPECT_THROW(ShardSpec::Parse("2/2"), std::invalid_argument);
  EXPECT_THROW(ShardSpec::Parse("1"), std::invalid_argument);
  EXPECT_THROW(ShardSpec::Parse("a/3"), std::invalid_argument);
}

class RunUnitsTest : public testing::Test {
 protected:
  void SetUp() override {
    catalogue_ = std::make_unique<Catalogue>(dir_.File("c.sqlite"));
    const int64_t dataset = catalogue_->UpsertDataset("d", "arkitscenes", "/data");
    for (const char* name : {"a", "b", "c"}) catalogue_->UpsertScene(dataset, name, name, "");
  }
  StageContext Context(const std::string& stage, const std::string& upstream, int value) {
    StageContext context{stage, upstream, {{"value", value}}, CommonStageOptions(), {}};
    context.common.catalogue = dir_.File("c.sqlite");
    context.common.progress = false;
    return context;
  }
  StageSummary Run(const StageContext& context, std::vector<std::string>* computed,
                   const std::string& fail_on = "") {
    int not_eligible = 0;
    const auto units = SelectUnits(context, catalogue_->Scenes(), &not_eligible);
    return RunUnits(context, catalogue_.get(), units, [&](const WorkUnit& unit) -> UnitWriter {
      computed->push_back(unit.scene);
      if (unit.scene == fail_on)
        throw DataError("/data/" + unit.scene + "/x.traj", "line 3", "NaN");
      return [](Catalogue&) { return std::string("ok"); };
    });
  }
  test::TempDir dir_;
  std::unique_ptr<Catalogue> catalogue_;
};

// Done units are skipped on rerun; a configuration change or --force redoes them; a failure is
// recorded with its reason, marks the scene failed, and the other units complete.
TEST_F(RunUnitsTest, SkipsDoneUnitsAndRecordsFailures) {
  std::vector<std::string> computed;
  StageSummary s = Run(Context("visibility", "", 1), &computed, "b");
  EXPECT_EQ(s.done, 2);
  EXPECT_EQ(s.failed, 1);
  EXPECT_EQ(s.ExitCode(), kExitUnitsFailed);
  EXPECT_EQ(s.failure_reasons.begin()->first, "/data/b/x.traj:line 3: NaN");
  const auto run = catalogue_->FindStageRun("visibility", "d/b");
  ASSERT_TRUE(run);
  EXPECT_EQ(run->status, "failed");
  EXPECT_EQ(catalogue_->Scenes()[1].status, "failed");
  EXPECT_EQ(catalogue_->Scenes()[1].failed_stage, "visibility");

  computed.clear();
  s = Run(Context("visibility", "", 1), &computed);  // only the failed unit is retried
  EXPECT_EQ(computed, (std::vector<std::string>{"b"}));
  EXPECT_EQ(s.skipped, 2);
  EXPECT_EQ(s.ExitCode(), kExitOk);
  EXPECT_EQ(catalogue_->Scenes()[1].status, "ok");

  computed.clear();
  Run(Context("visibility", "", 2), &computed);  // configuration changed
  EXPECT_EQ(computed.size(), 3u);
  computed.clear();
  StageContext forced = Context("visibility", "", 2);
  forced.common.force = true;
  Run(forced, &computed);
  EXPECT_EQ(computed.size(), 3u);
}

// Redoing an upstream unit makes the downstream unit stale; a scene failed upstream is not eligible
// downstream.
TEST_F(RunUnitsTest, UpstreamRerunInvalidatesDownstream) {
  std::vector<std::string> computed;
  Run(Context("ingest", "", 1), &computed);
  Run(Context("visibility", "ingest", 1), &computed);
  computed.clear();
  Run(Context("visibility", "ingest", 1), &computed);
  EXPECT_TRUE(computed.empty());
  StageContext force_a = Context("ingest", "", 1);
  force_a.common.force = true;
  force_a.common.units = {"a"};
  Run(force_a, &computed);
  computed.clear();
  Run(Context("visibility", "ingest", 1), &computed);
  EXPECT_EQ(computed, (std::vector<std::string>{"a"}));

  computed.clear();
  StageContext ingest_force = Context("ingest", "", 1);
  ingest_force.common.force = true;
  Run(ingest_force, &computed, "c");
  int not_eligible = 0;
  const auto units =
      SelectUnits(Context("visibility", "ingest", 1), catalogue_->Scenes(), &not_eligible);
  EXPECT_EQ(units.size(), 2u);
  EXPECT_EQ(not_eligible, 1);
}

// Unit filters: by name with or without the dataset, and by shard.
TEST_F(RunUnitsTest, FiltersUnits) {
  StageContext context = Context("x", "", 1);
  context.common.units = {"d/a", "c"};
  int not_eligible = 0;
  auto units = SelectUnits(context, catalogue_->Scenes(), &not_eligible);
  ASSERT_EQ(units.size(), 2u);
  EXPECT_EQ(units[0].name, "d/a");
  EXPECT_EQ(units[1].name, "d/c");
  std::set<std::string> seen;
  for (int k = 0; k < 2; ++k) {
    StageContext shard = Context("x", "", 1);
    shard.common.shard = std::to_string(k) + "/2";
    for (const auto& u : SelectUnits(shard, catalogue_->Scenes(), &not_eligible))
      EXPECT_TRUE(seen.insert(u.name).second);
  }
  EXPECT_EQ(seen.size(), 3u);
}

}  // namespace
}  // namespace xvc
