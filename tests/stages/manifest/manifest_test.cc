#include "stages/manifest/manifest.h"

#include <gtest/gtest.h>

#include <filesystem>

#include "geometry/error.h"
#include "tests/test_util.h"

namespace xvc {
namespace {

std::string ErrorOf(const std::string& path) {
  try {
    ReadManifest(path);
  } catch (const DataError& e) {
    return e.what();
  }
  return "";
}

// A manifest lists scenes explicitly or by glob; paths resolve relative to the manifest and through
// ${ENV}.
TEST(Manifest, ReadsListsAndGlobs) {
  test::TempDir dir;
  for (const char* s : {"41000001", "41000002", "52000001"})
    std::filesystem::create_directories(dir.path() / "raw" / s);
  test::WriteText(dir.File("m/a.yaml"),
                  "name: a\nkind: arkitscenes\nroot: ../raw\nscene_glob: \"41*\"\n");
  DatasetManifest m = ReadManifest(dir.File("m/a.yaml"));
  EXPECT_EQ(m.root, (dir.path() / "raw").string());
  EXPECT_EQ(m.scenes, (std::vector<std::string>{"41000001", "41000002"}));
  setenv("XVC_TEST_ROOT", dir.path().c_str(), 1);
  test::WriteText(
      dir.File("m/b.yaml"),
      "name: b\nkind: arkitscenes\nroot: ${XVC_TEST_ROOT}/raw\nscenes: [\"52000001\"]\n");
  m = ReadManifest(dir.File("m/b.yaml"));
  EXPECT_EQ(m.scenes, (std::vector<std::string>{"52000001"}));
}

// Unknown keys, wrong types, unknown kinds and roots that do not exist name the file, line and key.
TEST(Manifest, ErrorsNameFileLineAndKey) {
  test::TempDir dir;
  std::filesystem::create_directories(dir.path() / "raw" / "x");
  const std::string path = dir.File("m.yaml");
  test::WriteText(path, "name: a\nkind: arkitscenes\nroot: raw\nscenez: [x]\n");
  std::string e = ErrorOf(path);
  EXPECT_NE(e.find(path + ":line 4: unknown key 'scenez'"), std::string::npos) << e;
  test::WriteText(path, "name: a\nkind: megadepthh\nroot: raw\n");
  e = ErrorOf(path);
  EXPECT_NE(e.find(":line 2: key 'kind'"), std::string::npos) << e;
  test::WriteText(path, "name: a\nkind: arkitscenes\nroot: nowhere\n");
  e = ErrorOf(path);
  EXPECT_NE(e.find(":line 3: key 'root'"), std::string::npos) << e;
  EXPECT_NE(e.find("does not exist"), std::string::npos) << e;
  test::WriteText(path, "name: a\nkind: arkitscenes\nroot: raw\nscenes: {a: 1}\n");
  e = ErrorOf(path);
  EXPECT_NE(e.find(":line 4: key 'scenes': expected a list"), std::string::npos) << e;
  test::WriteText(path, "name: [a]\nkind: arkitscenes\nroot: raw\n");
  EXPECT_NE(ErrorOf(path).find("key 'name': expected a string"), std::string::npos);
  test::WriteText(path, "kind: arkitscenes\nroot: raw\n");
  EXPECT_NE(ErrorOf(path).find("missing required key 'name'"), std::string::npos);
  test::WriteText(path, "name: a\nkind: arkitscenes\nroot: raw\nscene_glob: \"zz*\"\n");
  EXPECT_NE(ErrorOf(path).find("matches no folder"), std::string::npos);
  test::WriteText(path, "name: a\n  kind: : arkitscenes\n");
  EXPECT_NE(ErrorOf(path).find("YAML syntax error"), std::string::npos);
  EXPECT_NE(ErrorOf(dir.File("none.yaml")).find("does not exist"), std::string::npos);
  unsetenv("XVC_UNSET_FOR_TEST");
  test::WriteText(path, "name: a\nkind: arkitscenes\nroot: ${XVC_UNSET_FOR_TEST}/raw\n");
  // The error names the line of the key that uses the variable, not line 1.
  EXPECT_NE(ErrorOf(path).find(":line 3: environment variable XVC_UNSET_FOR_TEST"),
            std::string::npos)
      << ErrorOf(path);
  test::WriteText(path, "name: a\nkind: arkitscenes\nroot: no-such-folder\n");
  EXPECT_NE(ErrorOf(path).find(":line 3: key 'root'"), std::string::npos) << ErrorOf(path);
  // Scene entries stay below the root: no absolute paths, no '..'.
  std::filesystem::create_directories(dir.File("raw/s1"));
  for (const char* scene : {"../outside", "/etc", "s1/../..", "."}) {
    test::WriteText(
        path, std::string("name: a\nkind: arkitscenes\nroot: raw\nscenes: [\"") + scene + "\"]\n");
    EXPECT_NE(ErrorOf(path).find(":line 4: key 'scenes': '" + std::string(scene) +
                                 "' is not a folder below the root"),
              std::string::npos)
        << scene << ": " << ErrorOf(path);
  }
  test::WriteText(path, "name: a\nkind: arkitscenes\nroot: raw\nscenes: [\"s1\"]\n");
  EXPECT_EQ(ErrorOf(path), "");
  // scene_groups: kapture only, one way of naming scenes, roots below the root.
  test::WriteText(path, "name: a\nkind: kapture\nroot: raw\nscene_groups:\n  b: [s1, s2]\n");
  EXPECT_EQ(ErrorOf(path), "");
  const DatasetManifest grouped = ReadManifest(path);
  EXPECT_EQ(grouped.scenes, std::vector<std::string>{"b"});
  EXPECT_EQ(grouped.scene_groups.at("b"), (std::vector<std::string>{"s1", "s2"}));
  test::WriteText(path, "name: a\nkind: colmap\nroot: raw\nscene_groups:\n  b: [s1]\n");
  EXPECT_NE(ErrorOf(path).find("only kapture datasets group roots"), std::string::npos);
  test::WriteText(path, "name: a\nkind: kapture\nroot: raw\nscene_groups:\n  b: [s1, ../x]\n");
  EXPECT_NE(ErrorOf(path).find(":line 5: key 'scene_groups': '../x' is not a folder below"),
            std::string::npos)
      << ErrorOf(path);
  test::WriteText(path,
                  "name: a\nkind: kapture\nroot: raw\nscenes: [s1]\nscene_groups:\n  b: [s1]\n");
  EXPECT_NE(ErrorOf(path).find("give one of 'scenes', 'scene_glob' and 'scene_groups'"),
            std::string::npos);
  // Benchmark test scenes of the kind are left out, with the reason; so are exclude_scenes.
  for (const char* scene : {"0015", "0022", "0100"})
    std::filesystem::create_directories(dir.File(std::string("md/") + scene));
  test::WriteText(path, "name: a\nkind: megadepth\nroot: md\nscene_glob: \"*\"\n");
  DatasetManifest md = ReadManifest(path);
  EXPECT_EQ(md.scenes, std::vector<std::string>{"0100"});
  ASSERT_EQ(md.excluded.size(), 2u);
  EXPECT_NE(md.excluded.at("0015").find("test scene of MegaDepth-1500"), std::string::npos);
  test::WriteText(path,
                  "name: a\nkind: megadepth\nroot: md\nscene_glob: \"*\"\n"
                  "exclude_benchmarks: false\nexclude_scenes: [\"0100\"]\n");
  md = ReadManifest(path);
  EXPECT_EQ(md.scenes, (std::vector<std::string>{"0015", "0022"}));
  EXPECT_EQ(md.excluded.at("0100"), "excluded by the manifest");
  // The same folder names under another kind are not MegaDepth's.
  test::WriteText(path, "name: a\nkind: colmap\nroot: md\nscene_glob: \"*\"\n");
  EXPECT_EQ(ReadManifest(path).scenes.size(), 3u);
  test::WriteText(path, "name: a\nkind: megadepth\nroot: md\nexclude_benchmarks: maybe\n");
  EXPECT_NE(ErrorOf(path).find("key 'exclude_benchmarks': expected true or false"),
            std::string::npos);
}

}  // namespace
}  // namespace xvc
