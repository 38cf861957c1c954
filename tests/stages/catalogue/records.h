#pragma once
// Catalogue records for the tests of the libraries that store or read them.

#include <string>

#include "geometry/pose.h"
#include "stages/catalogue/catalogue.h"

namespace xvc::test {

// A 640x480 pinhole image at `path`, looking at the origin from (1, 2, 3), session "s".
inline ImageRecord Image(const std::string& path) {
  ImageRecord image;
  image.path = path;
  image.width = 640;
  image.height = 480;
  image.params = {500, 501, 320, 240};
  image.cam_from_world = LookAt({1, 2, 3}, {0, 0, 0}, {0, 0, 1});
  image.timestamp_s = 12.5;
  image.session.push_back('s');  // not = "s": GCC 12 warns falsely (-Wrestrict) once inlined
  return image;
}

}  // namespace xvc::test
