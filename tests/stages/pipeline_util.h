#pragma once
// Helpers for the end-to-end tests that run the stage binaries as a user would.

#include <string>
#include <utility>
#include <vector>

#include "geometry/colmap.h"

namespace xvc::test {

struct CommandResult {
  int exit_code = 0;
  std::string output;  // stdout and stderr together
};

// Runs a shell command line, capturing its output.
CommandResult RunCommand(const std::string& command);

// Starts `argv` (the program, then its arguments) and kills it with SIGKILL as soon as `path`
// exists (polled every 2 ms, for at most `timeout_s`): true when the kill landed while it ran,
// false when it ended first or the file never came.
bool KillNineWhenFileAppears(const std::vector<std::string>& argv, const std::string& path,
                             int timeout_s = 120);

// A TCP port nobody listens on now on the loopback (for the data-parallel tests' rendezvous).
int FreePort();

// `<bin>/xvc-<stage> args...` (arguments are shell-quoted).
CommandResult RunStage(const std::string& stage, const std::vector<std::string>& args);

// Runs catalogue stages in order on `catalogue` (each gets --catalogue first, then its arguments);
// a stage that does not exit 0 is a fatal test failure naming it and its output.
void RunStagesOn(const std::string& catalogue,
                 const std::vector<std::pair<std::string, std::vector<std::string>>>& stages);

// A canonical text dump of a catalogue by natural keys (dataset, scene and image names), leaving
// out row ids and timestamps: two catalogues with the same content dump the same, whatever order
// their rows were written in.
std::string DumpCatalogue(const std::string& path);

// Renders small ARKitScenes-format rooms (160x120, few frames) into root for the given video ids.
void RenderSmallScenes(const std::string& root, const std::vector<std::string>& ids,
                       int frames = 24);

// A COLMAP model of `images` pinhole cameras (640x480) on a ring of radius 5 around the origin,
// all looking at it, and `points` 3D points in the cube [-1, 1]^3 each seen by every image; then
// `collapsed_points` more, 1e-5 in front of image 1's camera centre (a collapsed reconstruction).
ColmapModel RingModel(int images, int points, int collapsed_points = 0);

}  // namespace xvc::test
