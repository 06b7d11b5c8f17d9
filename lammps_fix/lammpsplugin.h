/* The plugin registration struct of LAMMPS (src/PLUGIN/lammpsplugin.h, not shipped in the
   wheel); the layout must match the LAMMPS that loads the plugin. */
#ifndef FLUCTLB_LAMMPSPLUGIN_H
#define FLUCTLB_LAMMPSPLUGIN_H

extern "C" {
typedef void *(lammpsplugin_factory1) (void *);
typedef void *(lammpsplugin_factory2) (void *, int, char **);

typedef struct {
  const char *version;
  const char *style;
  const char *name;
  const char *info;
  const char *author;
  union {
    lammpsplugin_factory1 *v1;
    lammpsplugin_factory2 *v2;
  } creator;
  void *handle;
} lammpsplugin_t;

typedef void (*lammpsplugin_regfunc)(lammpsplugin_t *, void *);
}

#endif
